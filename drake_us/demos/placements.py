"""Start placements of the probe on the skin: the numerics the data set and the station share.

A placement is a start pose near the scan site, turned and tilted away from the nominal vertical
start (DESIGN.md frames: the scan frame S, origin on the skin at the scan site, ``+z`` into the
body, ``+x`` cranial; the probe frame P, ``+z`` the beam, ``+x`` the array, ``+y`` elevation).
Angles are rad, lengths m.

The skin near the site is the anatomy's cylinder of radius R (``Patient.torso_radius_m``) about an
axis along S x through ``(0, 0, R)``. The contact point ``(x, R sin(s/R), R − R cos(s/R))`` is
given by ``x`` along the axis (cranial) and the arc length ``s`` around it; the probe's
orientation is the skin-normal frame there (S turned by ``s/R`` about x_S) followed by the
sonographer's z-x-y angles (``drake_us.demos.strategy.orientation``).

``sample_placement_values`` draws the examination benchmark's placements (yaw ±60°, tilt and rock
±12°, the contact point uniform on the 20 mm disc); the benchmark (``drake_us.examination``), the
station (``drake_us.station.patient``) and the data-set generator
(``GenerationConfig.start_placements='random'``) all use these functions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from drake_us.demos.strategy import orientation
from drake_us.geometry import quat_canonical, quat_from_axis_angle, quat_multiply


def placement_pose_S(yaw_rad: float, tilt_rad: float, rock_rad: float, offset_x_m: float,
                     offset_s_m: float, torso_radius_m: float) -> tuple[np.ndarray, np.ndarray]:
    """``(q_SP, p_SP)`` of a placement (``PlacementConfig``'s fields): the face centre on the skin
    cylinder of radius ``torso_radius_m`` at ``(offset_x, R sin φ, R − R cos φ)``, ``φ = s / R``,
    oriented ``R_x(φ) · orientation(yaw, tilt, rock)`` (the skin-normal frame, then the
    sonographer's z-x-y angles, ``drake_us.demos.strategy.orientation``). Canonical quaternion."""
    R = float(torso_radius_m)
    if not (math.isfinite(R) and R > 0):
        raise ValueError(f"placement: torso radius must be positive, got {R}")
    if abs(offset_s_m) >= 0.5 * math.pi * R:
        raise ValueError(f"placement: arc offset {offset_s_m} m is beyond a quarter of the torso "
                         f"(radius {R} m)")
    phi = offset_s_m / R
    p = np.array([offset_x_m, R * math.sin(phi), R - R * math.cos(phi)])
    q_SN = quat_from_axis_angle([1.0, 0.0, 0.0], phi)
    q = quat_multiply(q_SN, orientation(yaw_rad, tilt_rad, rock_rad))
    return quat_canonical(q), p


@dataclass(frozen=True)
class PlacementRanges:
    """Half-ranges of the sampled placement (rad, m)."""

    max_yaw_rad: float = math.radians(60.0)
    max_tilt_rad: float = math.radians(12.0)
    max_rock_rad: float = math.radians(12.0)
    max_offset_m: float = 0.020

    def __post_init__(self) -> None:
        for name in ("max_yaw_rad", "max_tilt_rad", "max_rock_rad", "max_offset_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"PlacementRanges: {name} must be finite and >= 0, got {v}")
        if self.max_tilt_rad >= math.pi / 2 or self.max_rock_rad >= math.pi / 2:
            raise ValueError("PlacementRanges: tilt and rock must stay below 90 degrees")


def sample_placement_values(seed: int, index: int, attempt: int = 0,
                            ranges: PlacementRanges | None = None
                            ) -> tuple[float, float, float, float, float]:
    """(yaw, tilt, rock, offset_x, offset_s) (rad, m) of candidate ``attempt`` of placement case
    ``index``: case 0 is the nominal placement (zeros); otherwise yaw, tilt and rock uniform in
    their ranges and the contact point uniform on the disc of skin of radius ``max_offset_m``.
    Deterministic in ``(seed, index, attempt)``, each from its own ``SeedSequence``."""
    if index == 0:
        return 0.0, 0.0, 0.0, 0.0, 0.0
    r = ranges or PlacementRanges()
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), int(index), int(attempt)]))
    yaw, tilt, rock = rng.uniform(-1.0, 1.0, 3) * [r.max_yaw_rad, r.max_tilt_rad, r.max_rock_rad]
    radius = r.max_offset_m * math.sqrt(rng.random())  # uniform on the disc
    angle = rng.uniform(0.0, 2.0 * math.pi)
    return (float(yaw), float(tilt), float(rock), radius * math.cos(angle),
            radius * math.sin(angle))
