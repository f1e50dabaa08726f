"""The training recipe: the one set of defaults that ``drake-us train`` (the shipped model) and
``drake-us evaluate`` (every task's models) both use, so the published tables describe the
shipped model's recipe. docs/skills.md says how each value was chosen (measured ablations).

Within the paper's recipe: 8x8 patches of 28x28, 40 visible, a 40-D image feature, GMM K = 16
on 50-D nodes. The encoder is narrower than the paper's 784-channel tokens (docs/skills.md:
the ablation and its speed).
"""

from __future__ import annotations

from drake_us.skills.mae import MaeConfig
from drake_us.skills.training import MaeTrainConfig

# The MAE with the auxiliary w head (weight 1; training-only, on the feature of the fixed
# inference patch set, which is also the training mask: one encoder pass), its 40-D feature the
# channel sum after the final LayerNorm (the norm's learned scale makes that sum a learned
# linear read-out), 6 epochs on 16,000 frames (1500 steps). Measured against the earlier
# recipe (pure MAE, random masks, 4 epochs on 4000 frames) on the benchmark's intra-patient
# task: GMM 3 sigma 11.04 deg / 1.81 N against 12.60 deg / 1.81 N (docs/skills.md, ablations).
MAE_RECIPE = MaeConfig(embed_dim=64, depth=2, num_heads=4, decoder_dim=64, decoder_depth=1,
                       decoder_heads=4, feature="postnorm", aux_weight=1.0, train_mask="fixed",
                       augment=0.0)
MAE_TRAIN_RECIPE = MaeTrainConfig(epochs=6, batch_size=64, lr=1e-3)
# How the 40 inference patches are chosen (drake_us.skills.patches.select_fixed_indices):
# ``variance`` (the most varying patches); ``knn`` (backward elimination by k-NN validation
# error on held-out training demonstrations) is measured in docs/skills.md.
FIXED_PATCHES = "variance"
GMM_REG_COVAR = 1e-3  # covariance floor of the GMM in the standardised space
MAE_MAX_IMAGES: int | None = 16000  # evenly spaced training frames the MAE sees (None: all)
GMM_N_INIT = 1  # EM starts of the GMM (K = 16 full covariances)
GMM_MAX_NODES: int | None = 20000  # evenly spaced nodes the GMMs and the MC are fitted on
MC_EPOCHS = 8
MC_HIDDEN = (128, 128)
# The MC scorer's objective (drake_us.skills.mc): ``kernel`` -- regress the bounded similarity
# exp(-d^2 / 2 s^2) to the true w on in-batch and near-miss candidates -- is the one whose
# best-of-N does not get worse as N grows; chosen on held-out training demonstrations of the
# intra-patient task (docs/skills.md, MC baseline; benchmarks/bench_mc_objectives.py).
MC_OBJECTIVE = "kernel"
