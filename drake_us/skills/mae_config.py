"""Sizes and training options of the MAE (``MaeConfig``): plain data, no torch.

Kept apart from :mod:`drake_us.skills.mae` (the torch module) so that a model directory's
configuration is read, and the numpy inference encoder (:mod:`drake_us.skills.inference`) is
built, without importing torch.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

from drake_us.skills.patches import NUM_KEPT, NUM_PATCHES

FEATURE_MODES = ("readout", "prenorm", "postnorm", "decoder_embed", "linear")
TRAIN_MASKS = ("random", "fixed")
W_DIM = 10  # the auxiliary head's target: quaternion (w, x, y, z) + wrench


class MaeConfigError(ValueError):
    """An MAE configuration value is out of range or unknown."""


@dataclass(frozen=True)
class MaeConfig:
    """Sizes of the MAE. Defaults are chosen for a 2-core CPU (docs/skills.md says why).

    embed_dim/depth/num_heads: encoder width, number of blocks, attention heads.
    decoder_dim/decoder_depth/decoder_heads: the same for the (training-only) decoder.
    mlp_ratio: hidden width of each block's MLP relative to its width.
    num_kept: patches kept per image (the paper: 40 of 64); also the feature dimension.
    norm_pix_loss: reconstruct per-patch standardised pixels (MAE paper's better variant).
    feature: where the channel sum is taken, one of ``FEATURE_MODES``.
    aux_weight: weight of the auxiliary w-prediction loss (0: pure MAE, no head).
    aux_pose_weight: weight of the quaternion's 4 entries against the wrench's 6 inside the
        auxiliary loss (a weighted mean of the squared errors; 1: the plain MSE).
    train_mask: ``random`` or ``fixed`` visible patches while training (module docstring).
    augment: amplitude ``a`` of the per-image gain jitter while training (0: none).
    """

    embed_dim: int = 64
    depth: int = 2
    num_heads: int = 4
    decoder_dim: int = 64
    decoder_depth: int = 1
    decoder_heads: int = 4
    mlp_ratio: float = 2.0
    num_kept: int = NUM_KEPT
    norm_pix_loss: bool = True
    feature: str = "prenorm"
    aux_weight: float = 0.0
    aux_pose_weight: float = 1.0
    train_mask: str = "random"
    augment: float = 0.0

    def __post_init__(self) -> None:
        for name in ("embed_dim", "depth", "num_heads", "decoder_dim", "decoder_depth",
                     "decoder_heads"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise MaeConfigError(f"MaeConfig.{name}: expected a positive integer, got {v!r}")
        if self.embed_dim % self.num_heads or self.embed_dim % 4:
            raise MaeConfigError(
                f"MaeConfig.embed_dim={self.embed_dim} must be divisible by num_heads="
                f"{self.num_heads} and by 4 (2-D sin-cos position code)")
        if self.decoder_dim % self.decoder_heads or self.decoder_dim % 4:
            raise MaeConfigError(
                f"MaeConfig.decoder_dim={self.decoder_dim} must be divisible by decoder_heads="
                f"{self.decoder_heads} and by 4")
        if not (isinstance(self.mlp_ratio, (int, float)) and 0 < self.mlp_ratio <= 16):
            raise MaeConfigError(
                f"MaeConfig.mlp_ratio: expected 0 < r <= 16, got {self.mlp_ratio!r}")
        if not isinstance(self.num_kept, int) or not 0 < self.num_kept < NUM_PATCHES:
            raise MaeConfigError(f"MaeConfig.num_kept: expected 1..63, got {self.num_kept!r}")
        if self.feature not in FEATURE_MODES:
            raise MaeConfigError(f"MaeConfig.feature: expected one of {FEATURE_MODES}, got "
                                 f"{self.feature!r}")
        if self.train_mask not in TRAIN_MASKS:
            raise MaeConfigError(f"MaeConfig.train_mask: expected one of {TRAIN_MASKS}, got "
                                 f"{self.train_mask!r}")
        if not isinstance(self.aux_pose_weight, (int, float)) \
                or isinstance(self.aux_pose_weight, bool) or not 0 < self.aux_pose_weight <= 1e3:
            raise MaeConfigError(f"MaeConfig.aux_pose_weight: expected 0 < a <= 1000, got "
                                 f"{self.aux_pose_weight!r}")
        for name, hi in (("aux_weight", 1e3), ("augment", 0.9)):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not 0 <= v <= hi:
                raise MaeConfigError(f"MaeConfig.{name}: expected 0..{hi:g}, got {v!r}")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> MaeConfig:
        if not isinstance(d, dict):
            raise MaeConfigError(f"MaeConfig: expected a mapping, got {type(d).__name__}")
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise MaeConfigError(f"MaeConfig: unknown keys {sorted(unknown)}")
        return cls(**d)
