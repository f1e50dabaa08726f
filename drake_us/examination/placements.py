"""Seeded probe placements of the examination benchmark, and whether the arm reaches them.

A placement is where an episode starts: the probe face on the skin near the scan site, turned
and tilted away from the nominal vertical start pose. Frames and conventions (DESIGN.md): the
scan frame S (origin on the skin at the scan site, ``+z`` into the body, ``+x`` cranial), the
probe frame P (``+z`` the beam, ``+x`` the array, ``+y`` elevation). Inside, angles are rad and
lengths m.

The skin near the site is the anatomy's cylinder of radius R (``Patient.torso_radius_m``) about an
axis along S x through ``(0, 0, R)``. A contact point is given in surface coordinates: ``x`` along
the axis (cranial) and the arc length ``s`` around it (toward ``+y_S``); the cylinder is
developable, so the distance along the skin from the scan site is exactly ``hypot(x, s)``. The
point is ``(x, R sin(s/R), R − R cos(s/R))``, on the skin, and the skin's inward normal there is
S's z turned by ``s/R`` about S x (``Patient.skin_normal_pose``).

The probe's pose in S is ``X_SP = X_SN · orientation(yaw, tilt, rock)``: N the skin-normal frame
at the contact point (``z_N`` inward, ``x_N`` cranial), then the sonographer's parameterisation
(``drake_us.demos.strategy.orientation``): yaw about the beam, tilt about the new array axis
(the sonographer's "fan"), rock about the new elevation axis. The face centre is on the skin.

Sampling (``sample_placement``): yaw uniform in ±60°, tilt and rock uniform in ±12°, the contact
point uniform on the disc of radius 20 mm of the skin around the site. Case 0 is the nominal
placement (identity, the station's start pose). Candidate ``attempt`` of case ``i`` is drawn
from its own stream ``SeedSequence([seed, i, attempt])``: cases do not depend on how many are
drawn, and a volunteer whose arm cannot reach attempt 0 gets attempt 1, ... (counted), while the
other volunteers keep attempt 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from pydrake.math import RigidTransform

from drake_us.anatomy import make_patient
from drake_us.arm import IK_SEED, make_arm_plant, solve_start_pose
from drake_us.demos.placements import PlacementRanges, placement_pose_S, sample_placement_values
from drake_us.geometry import quat_to_matrix, to_drake_transform
from drake_us.station.patient import placement_start_pose_S, start_pose_world
from drake_us.station.scenario import PlacementConfig
from drake_us.station.station import FACE_SIZE_M

#: The pressed pose's joint positions must lie this close to the skin pose's (rad, max-norm).
BRANCH_TOLERANCE_RAD = 0.5


class PlacementError(ValueError):
    """Bad placement input, or no reachable placement found; the message names what and where."""


@dataclass(frozen=True)
class Placement:
    """A start placement of the probe on the skin (angles rad, lengths m).

    Attributes:
      yaw_rad: rotation about the beam axis.
      tilt_rad: tilt about the array axis x_P (the sonographer's fan).
      rock_rad: tilt about the elevation axis y_P.
      offset_x_m: contact point along the skin, cranial (S x).
      offset_s_m: contact point along the skin around the torso (arc length toward +y_S).
      index: the case (0: nominal). attempt: which candidate of the case this is (0: first).
    """

    yaw_rad: float = 0.0
    tilt_rad: float = 0.0
    rock_rad: float = 0.0
    offset_x_m: float = 0.0
    offset_s_m: float = 0.0
    index: int = 0
    attempt: int = 0

    def __post_init__(self) -> None:
        for name in ("yaw_rad", "tilt_rad", "rock_rad", "offset_x_m", "offset_s_m"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                raise PlacementError(f"Placement: {name} must be a finite number, got {v!r}")
        if abs(self.tilt_rad) >= math.pi / 2 or abs(self.rock_rad) >= math.pi / 2:
            raise PlacementError(f"Placement: tilt {self.tilt_rad} and rock {self.rock_rad} rad "
                                 "must stay below 90 degrees")

    @property
    def offset_m(self) -> float:
        """Distance along the skin from the scan site to the contact point (m)."""
        return math.hypot(self.offset_x_m, self.offset_s_m)

    @property
    def is_nominal(self) -> bool:
        return not any((self.yaw_rad, self.tilt_rad, self.rock_rad, self.offset_x_m,
                        self.offset_s_m))

    def contact_point_S(self, torso_radius_m: float) -> np.ndarray:
        """The contact point on the skin in S (m), for skin radius ``torso_radius_m``."""
        R = _check_radius(torso_radius_m)
        if abs(self.offset_s_m) >= 0.5 * math.pi * R:
            raise PlacementError(f"Placement: arc offset {self.offset_s_m} m is beyond a quarter "
                                 f"of the torso (radius {R} m)")
        phi = self.offset_s_m / R
        return np.array([self.offset_x_m, R * math.sin(phi), R - R * math.cos(phi)])

    def pose_S(self, torso_radius_m: float) -> tuple[np.ndarray, np.ndarray]:
        """``(q_SP, p_SP)``: the probe's orientation (w, x, y, z, canonical) and face centre (m)
        in S, the face centre on the skin (``drake_us.station.patient.placement_pose_S``)."""
        self.contact_point_S(torso_radius_m)  # checks the arc offset
        return placement_pose_S(self.yaw_rad, self.tilt_rad, self.rock_rad, self.offset_x_m,
                                self.offset_s_m, torso_radius_m)

    def X_SP(self, torso_radius_m: float):
        """The pose as a ``pydrake.math.RigidTransform`` (P in S)."""
        return to_drake_transform(*self.pose_S(torso_radius_m))

    def config(self) -> PlacementConfig:
        """The scenario's ``placement:`` section for this placement."""
        return PlacementConfig(self.yaw_rad, self.tilt_rad, self.rock_rad, self.offset_x_m,
                               self.offset_s_m)

    def overrides(self) -> list[str]:
        """``--set`` overrides that start a scan from this placement."""
        return [f"placement.{k}={getattr(self, k)!r}" for k in (
            "yaw_rad", "tilt_rad", "rock_rad", "offset_x_m", "offset_s_m")]

    def beam_angle_rad(self, torso_radius_m: float) -> float:
        """Angle between the beam axis z_P and the skin's inward normal (rad)."""
        q, _ = self.pose_S(torso_radius_m)
        z_P = quat_to_matrix(q)[:, 2]
        phi = self.offset_s_m / _check_radius(torso_radius_m)
        normal = np.array([0.0, -math.sin(phi), math.cos(phi)])  # R_x(phi) e_z
        return float(np.arccos(np.clip(z_P @ normal, -1.0, 1.0)))

    def as_dict(self) -> dict:
        """Degrees and millimetres, for reports."""
        return {"index": self.index, "attempt": self.attempt,
                "yaw_deg": math.degrees(self.yaw_rad), "tilt_deg": math.degrees(self.tilt_rad),
                "rock_deg": math.degrees(self.rock_rad), "offset_x_mm": 1e3 * self.offset_x_m,
                "offset_s_mm": 1e3 * self.offset_s_m}


def _check_radius(torso_radius_m: float) -> float:
    R = float(torso_radius_m)
    if not (math.isfinite(R) and R > 0):
        raise PlacementError(f"torso_radius_m must be positive and finite, got {torso_radius_m}")
    return R


def _check_index(name: str, value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
        raise PlacementError(f"{name} must be an int >= 0, got {value!r}")
    return int(value)


def sample_placement(seed: int, index: int, attempt: int = 0,
                     ranges: PlacementRanges | None = None) -> Placement:
    """Candidate ``attempt`` of placement case ``index`` (case 0: the nominal placement).

    Deterministic in ``(seed, index, attempt)``; see the module docstring for the distribution.
    """
    seed, index, attempt = (_check_index(n, v) for n, v in
                            (("seed", seed), ("index", index), ("attempt", attempt)))
    if index == 0:
        return Placement(index=0, attempt=0)
    yaw, tilt, rock, x, s = sample_placement_values(seed, index, attempt, ranges)
    return Placement(yaw, tilt, rock, x, s, index=index, attempt=attempt)


def sample_placements(n: int, seed: int, ranges: PlacementRanges | None = None
                      ) -> list[Placement]:
    """Cases ``0 .. n-1`` (first candidates), case 0 nominal; reachability not checked."""
    n = _check_index("n", n)
    return [sample_placement(seed, i, 0, ranges) for i in range(n)]


# ------------------------------------------------------------------------------- reachability


@dataclass(frozen=True)
class ReachedPlacement:
    """A placement the arm reaches: its start joint positions (rad) and the candidates redrawn."""

    placement: Placement
    q_start: np.ndarray
    redraws: int


@dataclass
class PlacementSet:
    """A volunteer's reachable placements and the bookkeeping of the redraws."""

    volunteer: int
    seed: int
    placements: list[ReachedPlacement] = field(default_factory=list)
    #: Every candidate the arm did not reach, as (index, attempt).
    unreachable: list[tuple[int, int]] = field(default_factory=list)

    @property
    def redraws(self) -> int:
        return len(self.unreachable)


class Reachability:
    """Whether the arm reaches placements of one volunteer (Drake IK with joint limits).

    A placement is reachable when ``drake_us.station.solve_start_pose`` finds joint positions
    for the probe face at ``X_WS · X_SP`` and also ``press_depth_m`` further along the beam
    (the face pressed into the compliant skin; default: the anatomy's indentation at
    ``force_limit_N``), both within the iiwa's joint limits and on one IK branch (joint
    positions within ``BRANCH_TOLERANCE_RAD`` of each other).

    Args:
      volunteer_id: 1..24. patient: the anatomy (``make_patient(volunteer_id)`` by default).
      arm_plant: ``drake_us.station.make_arm_plant()`` by default.
    """

    def __init__(self, volunteer_id: int, patient=None, arm_plant=None,
                 press_depth_m: float | None = None, force_limit_N: float = 25.0) -> None:
        self.volunteer = int(volunteer_id)
        self.patient = patient if patient is not None else make_patient(self.volunteer)
        self.arm_plant = arm_plant if arm_plant is not None else make_arm_plant()
        self.X_WS = start_pose_world(self.volunteer, self.patient)
        if press_depth_m is None:
            press_depth_m = float(self.patient.indentation_m(force_limit_N))
        if not (math.isfinite(press_depth_m) and press_depth_m >= 0):
            raise PlacementError(f"Reachability: press_depth_m must be >= 0, got {press_depth_m}")
        self.press_depth_m = float(press_depth_m)

    @property
    def torso_radius_m(self) -> float:
        return float(self.patient.torso_radius_m)

    def X_WP(self, placement: Placement, depth_m: float = 0.0):
        """World pose of the probe face at the station's start pose for ``placement`` (lifted
        clear of the skin, ``placement_start_pose_S``), ``depth_m`` along its beam (m)."""
        X_SP = placement_start_pose_S(placement, self.torso_radius_m, FACE_SIZE_M)
        return self.X_WS @ X_SP @ RigidTransform([0.0, 0.0, float(depth_m)])

    def solve(self, placement: Placement) -> tuple[np.ndarray, bool]:
        """(joint positions at the skin (7, rad), reachable) for ``placement``."""
        q, ok = self._solve(self.X_WP(placement))
        if ok and self.press_depth_m > 0:
            q_press, ok = self._solve(self.X_WP(placement, self.press_depth_m), q)
            # the same IK branch: the arm presses without swinging through another posture
            ok = ok and float(np.max(np.abs(q_press - q))) <= BRANCH_TOLERANCE_RAD
        return q, ok

    def _solve(self, X_WP, q_near: np.ndarray | None = None) -> tuple[np.ndarray, bool]:
        """IK from the station's seed, then from ``q_near`` (the solver can fail from one seed
        and succeed from the other); the first success."""
        q = IK_SEED
        for seed in (IK_SEED,) if q_near is None else (IK_SEED, q_near):
            q, ok = solve_start_pose(self.arm_plant, X_WP, q_seed=seed)
            if ok:
                return np.asarray(q, dtype=np.float64), True
        return np.asarray(q, dtype=np.float64), False

    def placements(self, n: int, seed: int, ranges: PlacementRanges | None = None,
                   max_attempts: int = 20) -> PlacementSet:
        """Cases ``0 .. n-1``, each the first of its candidates the arm reaches.

        Raises ``PlacementError`` if case 0 (the station's own start pose) is unreachable or a
        case has no reachable candidate in ``max_attempts``.
        """
        n = _check_index("n", n)
        out = PlacementSet(self.volunteer, int(seed))
        for i in range(n):
            for attempt in range(max_attempts if i > 0 else 1):
                pl = sample_placement(seed, i, attempt, ranges)
                q, ok = self.solve(pl)
                if ok:
                    out.placements.append(ReachedPlacement(pl, q, attempt))
                    break
                out.unreachable.append((i, attempt))
            else:
                raise PlacementError(
                    f"volunteer {self.volunteer}: placement case {i} (seed {seed}) unreachable "
                    f"in {max_attempts if i > 0 else 1} candidate(s)")
        return out


def reachable_placements(volunteer_id: int, n: int, seed: int, **kwargs) -> PlacementSet:
    """``Reachability(volunteer_id).placements(n, seed, **kwargs)``."""
    return Reachability(volunteer_id).placements(n, seed, **kwargs)
