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

# The MAE with the auxiliary w head (training-only, on the feature of the fixed inference patch
# set, which is also the training mask: one encoder pass; the quaternion's four entries weigh 3
# against the wrench's six), width 128, its 40-D feature one learned linear read-out of the 40
# normed tokens (``feature="linear"``), 12 epochs on 16,000 frames (3000 steps). Measured on the
# benchmark through the evaluation harness against the k-NN-on-pixels reference
# (docs/skills.md, "The linear read-out, the patch set and the GMM's covariance floor";
# docs/results.md). The earlier recipe (width 64, channel sum after the norm, variance patches,
# 6 epochs, covariance floor 1e-3) reached 11.0 deg against the reference's 8.2 deg.
MAE_RECIPE = MaeConfig(embed_dim=128, depth=2, num_heads=4, decoder_dim=64, decoder_depth=1,
                       decoder_heads=4, feature="linear", aux_weight=1.0, aux_pose_weight=3.0,
                       train_mask="fixed", augment=0.0)
MAE_TRAIN_RECIPE = MaeTrainConfig(epochs=12, batch_size=64, lr=1e-3)
# How the 40 inference patches are chosen (drake_us.skills.patches.select_fixed_indices):
# ``knn`` -- backward elimination by k-NN validation error of w on held-out training
# demonstrations -- keeps the deep rows that ``variance`` (the most varying patches) drops.
FIXED_PATCHES = "knn"
# The covariance floor of the GMM in the standardised space. At 1e-3, 7-13 % of test predictions
# fall outside every 3-sigma region and adaptation costs 0.3-1.7 deg; at 0.1 it is rare and free.
GMM_REG_COVAR = 0.1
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
