"""Frames, quaternions and wrenches: the conventions of DESIGN.md in one place.

Quaternions are scalar first, ``(w, x, y, z)``, unit norm, as Drake's ``Quaternion``. Before any
statistics they are put in the canonical hemisphere ``w >= 0`` (q and -q are one rotation).
scipy's ``Rotation`` uses ``(x, y, z, w)``; convert only through this module.

Wrenches are ``(fx, fy, fz, tx, ty, tz)`` in N and N·m: the wrench the probe applies to the patient,
expressed in the sensor frame T about T's origin unless a function says otherwise.

Every quaternion function takes a single ``(4,)`` array or a batch ``(..., 4)`` and returns the same
leading shape. Angles are radians except where a name ends in ``_deg``.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydrake.common.eigen_geometry import Quaternion
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.math import SpatialForce

FloatArray = NDArray[np.float64]

#: Tolerance on |‖q‖ - 1| accepted as "unit" by ``check_unit_quaternion``.
UNIT_TOL = 1e-3


class GeometryError(ValueError):
    """A quaternion or wrench argument is malformed (shape, non-finite, zero norm)."""


def _as_quat(q: ArrayLike, name: str = "quaternion") -> FloatArray:
    a = np.asarray(q, dtype=np.float64)
    if a.ndim == 0 or a.shape[-1] != 4:
        raise GeometryError(f"{name}: expected shape (..., 4) in (w, x, y, z), got {a.shape}")
    if not np.isfinite(a).all():
        raise GeometryError(f"{name}: contains NaN or inf")
    return a


def _as_wrench(f: ArrayLike, name: str = "wrench") -> FloatArray:
    a = np.asarray(f, dtype=np.float64)
    if a.ndim == 0 or a.shape[-1] != 6:
        raise GeometryError(
            f"{name}: expected shape (..., 6) (fx, fy, fz, tx, ty, tz), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise GeometryError(f"{name}: contains NaN or inf")
    return a


# --------------------------------------------------------------------------- quaternions


def quat_normalize(q: ArrayLike) -> FloatArray:
    """q / ‖q‖; GeometryError for a zero-norm quaternion."""
    a = _as_quat(q)
    if a.ndim == 1:  # one quaternion: the controller's per-tick path
        n = math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2] + a[3] * a[3])
        if n < 1e-12:
            raise GeometryError("quaternion: zero norm cannot be normalised")
        return a / n
    n = np.linalg.norm(a, axis=-1, keepdims=True)
    if np.any(n < 1e-12):
        raise GeometryError("quaternion: zero norm cannot be normalised")
    return a / n


def quat_canonical(q: ArrayLike) -> FloatArray:
    """The representative of ±q with w >= 0 (a tie at w == 0 goes by the first non-zero x, y, z).

    The input is not renormalised; combine with ``quat_normalize`` where needed.
    """
    a = _as_quat(q)
    if a.ndim == 1:  # one quaternion: the same rule without the array machinery
        for v in a:
            if abs(v) > 1e-15:
                out = -a if v < 0 else a.copy()
                out[0] = abs(out[0])
                return out
        return a.copy()
    # First non-zero component decides the sign: w normally, x/y/z only when w == 0.
    nz = np.abs(a) > 1e-15
    first = np.argmax(nz, axis=-1)
    lead = np.take_along_axis(a, first[..., None], axis=-1)
    out = np.where(lead < 0, -a, a)
    out[..., 0] = np.abs(out[..., 0])  # only changes a |w| <= 1e-15 left negative by the tie rule
    return out


def quat_conjugate(q: ArrayLike) -> FloatArray:
    a = _as_quat(q)
    return a * np.array([1.0, -1.0, -1.0, -1.0])


def quat_multiply(q1: ArrayLike, q2: ArrayLike) -> FloatArray:
    """Hamilton product q1 ⊗ q2 (rotation q2 applied first, then q1), broadcasting."""
    a = _as_quat(q1, "q1")
    b = _as_quat(q2, "q2")
    w1, x1, y1, z1 = np.moveaxis(a, -1, 0)
    w2, x2, y2, z2 = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ],
        axis=-1,
    )


def quat_relative(q_ref: ArrayLike, q: ArrayLike) -> FloatArray:
    """The rotation of q relative to q_ref: ``q_ref⁻¹ ⊗ q`` (both in the same world frame).

    For world orientations ``R_WS`` (start pose) and ``R_WP`` this gives ``q_SP``.
    """
    return quat_multiply(quat_conjugate(quat_normalize(q_ref)), quat_normalize(q))


def quat_geodesic_deg(q1: ArrayLike, q2: ArrayLike) -> FloatArray | float:
    """Geodesic angle ``2·acos(|⟨q1, q2⟩|)`` between rotations, in degrees (sign-invariant)."""
    a = quat_normalize(q1)
    b = quat_normalize(q2)
    # Equal to 2·acos(|⟨a, b⟩|) but accurate near 0 (acos is ill-conditioned at 1).
    s = np.where(np.sum(a * b, axis=-1, keepdims=True) < 0, -1.0, 1.0)
    out = np.degrees(4.0 * np.arctan2(np.linalg.norm(a - s * b, axis=-1),
                                      np.linalg.norm(a + s * b, axis=-1)))
    return float(out) if np.ndim(out) == 0 else out


def quat_to_matrix(q: ArrayLike) -> FloatArray:
    """Rotation matrices ``(..., 3, 3)`` from (w, x, y, z) quaternions (normalised first)."""
    w, x, y, z = np.moveaxis(quat_normalize(q), -1, 0)
    m = np.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        axis=-1,
    )
    return m.reshape(m.shape[:-1] + (3, 3))


def matrix_to_quat(R: ArrayLike) -> FloatArray:
    """Canonical (w >= 0) unit quaternions from rotation matrices ``(..., 3, 3)``."""
    m = np.asarray(R, dtype=np.float64)
    if m.shape[-2:] != (3, 3):
        raise GeometryError(f"rotation matrix: expected shape (..., 3, 3), got {m.shape}")
    flat = m.reshape(-1, 3, 3)
    # Shepperd / Markley: from the largest of (trace, R00, R11, R22), the quaternion column of
    # the symmetric 4x4 matrix whose dominant eigenvector it is (scipy's from_matrix does the
    # same; here in numpy, since scipy.spatial costs ~0.15 s of start-up), then normalised.
    r00, r11, r22 = flat[:, 0, 0], flat[:, 1, 1], flat[:, 2, 2]
    tr = r00 + r11 + r22
    choice = np.argmax(np.stack([r00, r11, r22, tr], axis=1), axis=1)
    d21, d02, d10 = flat[:, 2, 1] - flat[:, 1, 2], flat[:, 0, 2] - flat[:, 2, 0], \
        flat[:, 1, 0] - flat[:, 0, 1]
    s01, s02, s12 = flat[:, 0, 1] + flat[:, 1, 0], flat[:, 0, 2] + flat[:, 2, 0], \
        flat[:, 1, 2] + flat[:, 2, 1]
    cols = np.stack([  # (w, x, y, z) candidates, each 4x the quaternion times one component
        np.stack([d21, 1 + 2 * r00 - tr, s01, s02], axis=1),
        np.stack([d02, s01, 1 + 2 * r11 - tr, s12], axis=1),
        np.stack([d10, s02, s12, 1 + 2 * r22 - tr], axis=1),
        np.stack([1 + tr, d21, d02, d10], axis=1),
    ], axis=1)
    q = cols[np.arange(flat.shape[0]), choice]
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    return quat_canonical(q).reshape(m.shape[:-2] + (4,))


def quat_from_axis_angle(axis: ArrayLike, angle: ArrayLike) -> FloatArray:
    """Quaternion of a rotation by ``angle`` (rad) about unit ``axis`` (normalised here)."""
    ax = np.asarray(axis, dtype=np.float64)
    n = np.linalg.norm(ax, axis=-1, keepdims=True)
    if np.any(n < 1e-12):
        raise GeometryError("axis: zero length")
    ax = ax / n
    half = 0.5 * np.asarray(angle, dtype=np.float64)[..., None]
    return np.concatenate([np.cos(half), np.sin(half) * ax], axis=-1)


def quat_rotate(q: ArrayLike, v: ArrayLike) -> FloatArray:
    """Rotates vectors ``(..., 3)`` by quaternions."""
    return np.einsum("...ij,...j->...i", quat_to_matrix(q), np.asarray(v, dtype=np.float64))


def check_unit_quaternion(q: ArrayLike, tol: float = UNIT_TOL) -> NDArray[np.bool_]:
    """Boolean mask of entries whose norm is within ``tol`` of 1 (shape ``q.shape[:-1]``)."""
    a = np.asarray(q, dtype=np.float64)
    return np.abs(np.linalg.norm(a, axis=-1) - 1.0) <= tol


# scipy's Rotation is (x, y, z, w): the boundary is here and only here.


def to_scipy_quat(q: ArrayLike) -> FloatArray:
    """(w, x, y, z) -> scipy's (x, y, z, w)."""
    return np.roll(_as_quat(q), -1, axis=-1)


def from_scipy_quat(q_xyzw: ArrayLike) -> FloatArray:
    """scipy's (x, y, z, w) -> (w, x, y, z)."""
    return np.roll(_as_quat(q_xyzw, "scipy quaternion"), 1, axis=-1)


def to_scipy_rotation(q: ArrayLike):
    """scipy ``Rotation`` (single or stacked) from (w, x, y, z) quaternions."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_quat(to_scipy_quat(quat_normalize(q)))


def from_scipy_rotation(rot) -> FloatArray:
    """Canonical (w, x, y, z) quaternion(s) from a scipy ``Rotation``."""
    return quat_canonical(from_scipy_quat(rot.as_quat()))


# Drake: Quaternion is (w, x, y, z) too; RotationMatrix and RigidTransform wrap it.


def to_drake_rotation(q: ArrayLike):
    """``pydrake.math.RotationMatrix`` from one (w, x, y, z) quaternion."""

    a = quat_normalize(q)
    if a.shape != (4,):
        raise GeometryError(f"to_drake_rotation: expected one quaternion (4,), got {a.shape}")
    return RotationMatrix(Quaternion(a))


def from_drake_rotation(R) -> FloatArray:
    """Canonical (w, x, y, z) quaternion of a ``RotationMatrix`` (or a ``RigidTransform``)."""
    rot = R.rotation() if hasattr(R, "rotation") else R
    return quat_canonical(np.asarray(rot.ToQuaternion().wxyz(), dtype=np.float64))


def to_drake_transform(q: ArrayLike, p: ArrayLike):
    """``RigidTransform`` from a (w, x, y, z) quaternion and a translation (m)."""

    p = np.asarray(p, dtype=np.float64)
    if p.shape != (3,):
        raise GeometryError(f"to_drake_transform: translation must be (3,), got {p.shape}")
    return RigidTransform(to_drake_rotation(q), p)


def from_drake_transform(X) -> tuple[FloatArray, FloatArray]:
    """(canonical quaternion, translation) of a ``RigidTransform``."""
    return from_drake_rotation(X.rotation()), np.asarray(X.translation(), dtype=np.float64)


# --------------------------------------------------------------------------- wrenches


def wrench_express(wrench: ArrayLike, R_BA: ArrayLike) -> FloatArray:
    """Re-expresses a wrench given in frame A in frame B (same reference point).

    ``R_BA`` is the orientation of A in B: a ``(..., 3, 3)`` matrix or a ``(..., 4)`` quaternion.
    """
    f = _as_wrench(wrench)
    R = np.asarray(R_BA, dtype=np.float64)
    if R.shape[-1] == 4:
        R = quat_to_matrix(R)
    elif R.shape[-2:] != (3, 3):
        raise GeometryError(f"R_BA: expected (..., 3, 3) or (..., 4), got {R.shape}")
    force = np.einsum("...ij,...j->...i", R, f[..., :3])
    torque = np.einsum("...ij,...j->...i", R, f[..., 3:])
    return np.concatenate([force, torque], axis=-1)


def wrench_shift(wrench: ArrayLike, p_PQ: ArrayLike) -> FloatArray:
    """Moves the reference point of a wrench from P to Q: ``τ_Q = τ_P − p_PQ × f``.

    ``p_PQ`` (m) is the vector from P to Q expressed in the wrench's frame. The force is unchanged.
    """
    f = _as_wrench(wrench)
    r = np.asarray(p_PQ, dtype=np.float64)
    if r.shape[-1] != 3:
        raise GeometryError(f"p_PQ: expected (..., 3), got {r.shape}")
    force = f[..., :3]
    torque = f[..., 3:] - np.cross(np.broadcast_to(r, force.shape), force)
    return np.concatenate([force, torque], axis=-1)


def wrench_to_drake(wrench: ArrayLike):
    """``pydrake.multibody.math.SpatialForce`` (torque first) from (fx, fy, fz, tx, ty, tz)."""

    f = _as_wrench(wrench)
    if f.shape != (6,):
        raise GeometryError(f"wrench_to_drake: expected one wrench (6,), got {f.shape}")
    return SpatialForce(tau=f[3:], f=f[:3])


def wrench_from_drake(F) -> FloatArray:
    """(fx, fy, fz, tx, ty, tz) from a ``SpatialForce`` (whose own order is torque first)."""
    return np.concatenate([np.asarray(F.translational()), np.asarray(F.rotational())])


def weight_wrench(g_T: ArrayLike, mass_kg: float, com_T: ArrayLike) -> FloatArray:
    """The wrench (fx fy fz tx ty tz; N, N·m) of a body's weight, about the origin of T and in T:
    force ``m g_T``, moment ``c × m g_T`` for gravity ``g_T`` (m/s², ``(..., 3)``, expressed in T)
    and the centre of mass ``c`` (m, in T). The one implementation behind the simulated F/T
    sensor's gravity compensation and the hardware calibration's load model."""
    g = np.asarray(g_T, dtype=np.float64)
    f = float(mass_kg) * g
    c = np.asarray(com_T, dtype=np.float64)
    fx, fy, fz = f[..., 0], f[..., 1], f[..., 2]
    out = np.empty(f.shape[:-1] + (6,))
    out[..., :3] = f
    # c × f written out: np.cross costs more than the rest together at these sizes
    out[..., 3] = c[..., 1] * fz - c[..., 2] * fy
    out[..., 4] = c[..., 2] * fx - c[..., 0] * fz
    out[..., 5] = c[..., 0] * fy - c[..., 1] * fx
    return out
