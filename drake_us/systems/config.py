"""The skill's typed settings: the scenario's ``skill:`` section (SI units).

Plain dataclass with types pydrake's ``yaml_load_typed`` reads (no ``from __future__ import
annotations`` here).
"""

import dataclasses as dc
import math
import typing


@dc.dataclass
class SkillConfig:
    """Which learned skill runs in the loop, and when its systems sample (s)."""

    #: Skill model directory (``drake-us train --out``), or a shipped model's name
    #: (``drake_us.resources.SHIPPED_MODELS``: ``default``, the paper's image-only GMM;
    #: ``examination``, the best examination skill); empty: ``default``.
    model: str = ""
    #: Image period (s) of the encoder and the policy; null: the station's image rate
    #: (``probe.image_rate_hz`` in simulation, the video capture's rate on hardware).
    image_period_s: typing.Optional[float] = None  # noqa: UP045 - read by pydrake's loader
    #: Encoder and policy sample this long after each image (s), in that order.
    encoder_offset_s: float = 0.002
    policy_offset_s: float = 0.004
    #: torch threads of the encoder (1 is fastest at batch one).
    torch_threads: int = 1

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Raises ValueError naming the invalid field."""
        p = self.image_period_s
        if p is not None and not (math.isfinite(p) and 0 < p <= 10.0):
            raise ValueError(f"image_period_s: must be in (0, 10] s or null, got {p}")
        if not (math.isfinite(self.encoder_offset_s) and math.isfinite(self.policy_offset_s)
                and 0 <= self.encoder_offset_s <= self.policy_offset_s):
            raise ValueError("encoder_offset_s, policy_offset_s: need 0 <= encoder <= policy, got "
                             f"{self.encoder_offset_s}, {self.policy_offset_s}")
        if p is not None and self.policy_offset_s >= p:
            raise ValueError(f"policy_offset_s {self.policy_offset_s} s must be below the image "
                             f"period {p} s")
        if not 1 <= int(self.torch_threads) <= 256:
            raise ValueError(f"torch_threads: must be in 1..256, got {self.torch_threads}")
