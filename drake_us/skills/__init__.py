"""Skill learning (the paper's offline stage and online prediction step).

- :mod:`~drake_us.skills.patches`: the 8x8 grid of 28x28 patches, masking, fixed inference set
- :mod:`~drake_us.skills.mae`: masked autoencoder and the 40-D feature (``MaeEncoder``)
- :mod:`~drake_us.skills.inference`: the encoder at inference in numpy (no torch import)
- :mod:`~drake_us.skills.training`: seeded, resumable, DDP-capable MAE training
- :mod:`~drake_us.skills.gmr`: Gaussian mixture regression and Mahalanobis geometry (numpy)
- :mod:`~drake_us.skills.policy`: ``GmmSkillPolicy`` (fit, GMR, m-sigma evaluation, adaptation)
- :mod:`~drake_us.skills.mc`: the MC baseline (contrastive MLP scorer, best of N)
- :mod:`~drake_us.skills.model`: ``SkillModel`` and its model directory (save / validated load)
- :mod:`~drake_us.skills.pipeline`: train all three parts from arrays or an HDF5 data set
- :mod:`~drake_us.skills.synthetic`: small generated data for tests and benchmarks
"""

from drake_us.skills.mae_config import MaeConfig
from drake_us.skills.model import ModelLoadError, SkillModel
from drake_us.skills.policy import GmmSkillPolicy, SkillPrediction

#: Names whose modules import torch: imported on first use (``from drake_us.skills import
#: MaeEncoder``), so that loading a model for the control loop does not import torch.
_LAZY = {"MaeEncoder": "drake_us.skills.mae", "MaskedAutoencoder": "drake_us.skills.mae",
         "McBaseline": "drake_us.skills.mc", "MaeTrainConfig": "drake_us.skills.training",
         "train_mae": "drake_us.skills.training"}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'drake_us.skills' has no attribute {name!r}")


__all__ = [
    "GmmSkillPolicy",
    "MaeConfig",
    "MaeEncoder",
    "MaeTrainConfig",
    "MaskedAutoencoder",
    "McBaseline",
    "ModelLoadError",
    "SkillModel",
    "SkillPrediction",
    "train_mae",
]
