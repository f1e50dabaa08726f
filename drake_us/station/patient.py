"""The patient in the plant: where the scan site is, and a compliant torso matched to the
anatomy's force/indentation law.

Numerics here need no simulator: the world pose of the scan frame S, and the hydroelastic modulus
that makes the plant's contact reproduce the anatomy's linear law

    indentation δ = F · h / (E · A)          (F normal force N, h compliant thickness m,
                                              E effective modulus Pa, A contact area m²)

The anatomy's skin near the scan site is a cylinder of radius R (``torso_radius_m``) about an
axis along S x through (0, 0, R). The plant's torso is Drake's compliant-hydroelastic Cylinder of
that radius and axis: its pressure field rises linearly from 0 on the skin to E_h on the axis,
``p = E_h · depth / R``. A rigid flat face of area ``A_face`` pressed to depth δ carries
``F = E_h A_face δ / R``; equal slopes give ``E_h = E · (A / A_face) · (R / h)``.

The face is flat across the elevation (width w = 20 mm) while the skin curves, so its edges sit
``w²/(8R)`` (≈ 0.35 mm) shallower than its centre: once the whole face touches, the plant's
centre depth exceeds the law's indentation by the mean sag ``w²/(24R)`` (≈ 0.12 mm).

World layout (documented in docs/station.md), all metres:
    robot base (iiwa_link_0) at the world origin, z up;
    the bed along world y (patient's head toward +y), mattress top at ``BED_TOP_Z``;
    the patient lies on the right side, left flank up; S sits on the flank skin at
    ``(SCAN_SITE_X, SCAN_SITE_Y, BED_TOP_Z + flank height)`` with
    ``x_S = +y_W`` (cranial), ``y_S = +x_W``, ``z_S = −z_W`` (into the body).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix

from drake_us.anatomy import make_patient
from drake_us.cohort import Volunteer, volunteer
from drake_us.demos.placements import (  # noqa: F401 - re-exported: the station's placement API
    PlacementRanges,
    placement_pose_S,
    sample_placement_values,
)
from drake_us.geometry import quat_to_matrix
from drake_us.ultrasound import ProbeSpec, UltrasoundSimulator

#: Mattress top height in the world (m): the arm is mounted on a stand beside the bed.
BED_TOP_Z = -0.20
#: World x, y of the scan site (m).
SCAN_SITE_X = 0.58
SCAN_SITE_Y = 0.0
#: Rotation R_WS (columns are S's axes in W).
R_WS = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


class ContactLaw(Protocol):
    """What the station needs from ``drake_us.anatomy.Patient``."""

    effective_modulus_pa: float
    compliant_thickness_m: float
    contact_area_m2: float
    torso_radius_m: float

    def indentation_m(self, force_N: float) -> float: ...


def flank_height_m(v: Volunteer) -> float:
    """Height of the left-flank skin above the mattress for a patient lying on the right side (m).

    The transverse torso width at the kidneys (L1–L2) grows with BMI; men's are wider. Linear fit to
    the anthropometric range 0.24 m (BMI 16) .. 0.37 m (BMI 27), plus 0.02 m for men.
    """
    return 0.285 + 0.011 * (v.bmi - 21.0) + (0.02 if v.gender == "male" else 0.0)


def scan_frame_in_world(volunteer_id: int, patient: object | None = None) -> np.ndarray:
    """4×4 homogeneous X_WS of the scan frame at breathing phase 0 (exhaled) for a volunteer.

    If ``patient`` exposes ``flank_height_m`` (m) it is used, else ``flank_height_m(volunteer)``
    raised, if needed, so that the torso cylinder (radius ``patient.torso_radius_m``) clears the
    mattress.
    """
    v = volunteer(volunteer_id)
    height = getattr(patient, "flank_height_m", None) if patient is not None else None
    if height is None:
        height = flank_height_m(v)
        radius = getattr(patient, "torso_radius_m", None)
        if radius is not None:  # the torso cylinder must clear the mattress
            height = max(height, 2.0 * float(radius) + 0.01)
    X = np.eye(4)
    X[:3, :3] = R_WS
    X[:3, 3] = [SCAN_SITE_X, SCAN_SITE_Y, BED_TOP_Z + float(height)]
    return X


@dataclass(frozen=True)
class TorsoSpec:
    """The compliant torso cylinder: radius (m), length along S x (m), modulus E_h (Pa)."""

    radius_m: float
    length_m: float
    hydroelastic_modulus_pa: float

    def force_N(self, depth_m: float, face_area_m2: float, face_width_m: float = 0.0) -> float:
        """Normal force (N) of a flat rigid face (area, width across the curvature) whose centre
        is ``depth_m`` below the skin, all of it in contact (``depth_m >= width²/(8R)``)."""
        sag = face_width_m**2 / (24.0 * self.radius_m)
        return self.hydroelastic_modulus_pa * face_area_m2 * max(depth_m - sag, 0.0) / (
            self.radius_m
        )


def matched_torso(
    law: ContactLaw, torso_radius_m: float, face_area_m2: float, length_m: float
) -> TorsoSpec:
    """The compliant cylinder whose contact slope dF/dδ equals the anatomy law's E·A/h."""
    E = float(law.effective_modulus_pa)
    h = float(law.compliant_thickness_m)
    A = float(law.contact_area_m2)
    R = float(torso_radius_m)
    for name, val in (("effective_modulus_pa", E), ("compliant_thickness_m", h),
                      ("contact_area_m2", A), ("face_area_m2", face_area_m2),
                      ("torso_radius_m", R), ("length_m", length_m)):
        if not (np.isfinite(val) and val > 0):
            raise ValueError(f"matched_torso: {name} must be positive and finite, got {val}")
    return TorsoSpec(radius_m=R, length_m=float(length_m),
                     hydroelastic_modulus_pa=E * (A / face_area_m2) * (R / h))


def breathing_displacement(t: np.ndarray | float, amplitude_m: float, period_s: float):
    """Outward skin displacement (m) and its rate (m/s) at time t (s): A(1 − cos 2πt/T)/2."""
    w = 2.0 * np.pi / period_s
    return 0.5 * amplitude_m * (1.0 - np.cos(w * t)), 0.5 * amplitude_m * w * np.sin(w * t)


def start_pose_world(volunteer_id: int, patient=None) -> RigidTransform:
    """X_WP of the vertical start pose: P = S, probe face on the skin at the scan site."""
    X = scan_frame_in_world(volunteer_id, patient)
    return RigidTransform(RotationMatrix(X[:3, :3]), X[:3, 3])


def default_patient(volunteer_id: int):
    """The anatomy's patient of a volunteer (``drake_us.anatomy.make_patient``)."""
    return make_patient(volunteer_id)


def default_renderer(patient) -> UltrasoundSimulator:
    """The station's default image source: the B-mode simulator with the default probe."""
    return UltrasoundSimulator(patient, ProbeSpec())


def placement_start_pose_S(placement, torso_radius_m: float,
                           face_size_m: tuple[float, float]) -> RigidTransform:
    """X_SP the station starts from: the placement's pose lifted along −z_P until no corner of the
    face (``face_size_m``: array × elevation, m) is below the skin's tangent plane at the contact
    point (the approach descends from there)."""
    q, p = placement_pose_S(placement.yaw_rad, placement.tilt_rad, placement.rock_rad,
                            placement.offset_x_m, placement.offset_s_m, torso_radius_m)
    R_SP = quat_to_matrix(q)
    phi = placement.offset_s_m / float(torso_radius_m)
    n_S = np.array([0.0, -math.sin(phi), math.cos(phi)])  # inward skin normal at the point
    hx, hy = 0.5 * face_size_m[0], 0.5 * face_size_m[1]
    corners = np.array([[sx * hx, sy * hy, 0.0] for sx in (-1, 1) for sy in (-1, 1)])
    depth = corners @ (R_SP.T @ n_S)  # how far below the tangent plane each corner is
    along = float(R_SP[:, 2] @ n_S)   # cos of the beam's angle to the normal
    lift = max(0.0, float(depth.max())) / max(along, 1e-6)
    return RigidTransform(RotationMatrix(R_SP), p - lift * R_SP[:, 2])
