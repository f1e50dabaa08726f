"""Gravity compensation of the probe's weight on the F/T sensor, and its calibration.

Model (in the sensor frame T, about T's origin; sign: the wrench the probe applies to the patient)::

    raw_T = contact_T + bias + g_load_T(q_WT)
    g_load_T = ( -m g_T ,  c_T x (-m g_T) ),    g_T = R_WT^T (0, 0, -g)

Statics of the probe (mass m, centre of mass c_T in T) hanging on the sensor: with no contact the
sensor carries the weight, which reads as the probe pulling *away* from the patient when vertical
(``fz = -m g``); in contact the reading is the contact wrench minus that load. ``q_WT`` is the
orientation of T in a world frame W whose ``-z`` is gravity, scalar first (w, x, y, z).

Calibration: with the probe in the air, in several static orientations, the model is linear in the
10 unknowns ``x = (bias_F (3), bias_tau (3), m, m c (3))``::

    F   = bias_F   - g_T m
    tau = bias_tau + [g_T]x (m c)          ([a]x b = a x b)

``fit_calibration`` solves it by least squares. It is identifiable only if the gravity directions
seen in T are not all parallel and not all in a line (at least 3 poses whose ``g_T`` are affinely
independent); poses that are too similar give a clear ``CalibrationError`` instead of a bad fit.
Results are saved and loaded as JSON with validation.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from drake_us.checks import (
    GRAVITY_RANGE_MPS2,
    MAX_CALIBRATION_CONDITION,
    MAX_CALIBRATION_RESIDUAL_FORCE_N,
    MAX_CALIBRATION_RESIDUAL_TORQUE_NM,
    MAX_COM_DISTANCE_M,
    MAX_PROBE_MASS_KG,
    check_range,
    check_wrench,
)
from drake_us.geometry import quat_from_axis_angle, quat_multiply, weight_wrench

FloatArray = NDArray[np.float64]

STANDARD_GRAVITY = 9.80665
FORMAT = "drake_us.ft_calibration"
VERSION = 1


class CalibrationError(ValueError):
    """A calibration cannot be fitted (too few or too similar poses, bad data) or a file is bad."""


def gravity_in_T(q_WT: ArrayLike, gravity: float = STANDARD_GRAVITY) -> FloatArray:
    """Gravity acceleration (m/s²) expressed in T, ``(..., 3)``, for orientations ``(..., 4)``.

    ``g_T = R_WTᵀ (0, 0, -g) = -g · (third row of R_WT)``; the quaternion is normalised first.
    """
    q = np.asarray(q_WT, dtype=np.float64)
    if q.shape[-1:] != (4,) or not np.isfinite(q).all():
        raise CalibrationError(f"orientation: expected finite (..., 4) (w, x, y, z), got {q.shape}")
    n2 = np.sum(q * q, axis=-1)
    if (n2 < 1e-12).any():
        raise CalibrationError("orientation: zero quaternion")
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    s = 2.0 / n2
    row = np.stack([s * (x * z - w * y), s * (y * z + w * x), 1.0 - s * (x * x + y * y)], axis=-1)
    return -float(gravity) * row


def gravity_wrench(
    q_WT: ArrayLike, mass_kg: float, com_T: ArrayLike, gravity: float = STANDARD_GRAVITY
) -> FloatArray:
    """The probe's weight as it appears in the reading, ``(..., 6)`` in N and N·m (see module)."""
    return -weight_wrench(gravity_in_T(q_WT, gravity), mass_kg, com_T)


@dataclass(frozen=True)
class FtCalibration:
    """Bias and probe inertial parameters for gravity compensation.

    Attributes:
      bias: (6,) sensor offset in T, N and N·m.
      mass_kg: probe mass below the sensor (kg).
      com_T: (3,) probe centre of mass in T (m).
      gravity: gravity magnitude used in the fit (m/s²).
      fit: fit diagnostics (number of samples, residual RMS, spread of poses); informational.
    """

    bias: tuple[float, ...] = (0.0,) * 6
    mass_kg: float = 0.0
    com_T: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gravity: float = STANDARD_GRAVITY
    fit: dict = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        b = np.asarray(self.bias, dtype=np.float64)
        c = np.asarray(self.com_T, dtype=np.float64)
        if b.shape != (6,) or not np.all(np.isfinite(b)):
            raise CalibrationError(f"FtCalibration.bias: expected 6 finite numbers, got {b.shape}")
        check_wrench(b, "FtCalibration.bias", error=CalibrationError)
        if c.shape != (3,) or not np.all(np.isfinite(c)):
            raise CalibrationError(f"FtCalibration.com_T: expected 3 finite numbers, got {c.shape}")
        check_range(float(np.linalg.norm(c)), "FtCalibration.com_T distance from the sensor",
                    0.0, MAX_COM_DISTANCE_M, unit="m", error=CalibrationError)
        check_range(self.mass_kg, "FtCalibration.mass_kg", 0.0, MAX_PROBE_MASS_KG, unit="kg",
                    error=CalibrationError)
        check_range(self.gravity, "FtCalibration.gravity", *GRAVITY_RANGE_MPS2, unit="m/s^2",
                    error=CalibrationError)
        object.__setattr__(self, "bias", tuple(float(x) for x in b))
        object.__setattr__(self, "com_T", tuple(float(x) for x in c))
        object.__setattr__(self, "mass_kg", float(self.mass_kg))
        object.__setattr__(self, "gravity", float(self.gravity))

    def load_wrench(self, q_WT: ArrayLike) -> FloatArray:
        """Bias plus gravity load ``(..., 6)``: what the sensor reads with no contact."""
        return np.asarray(self.bias) + gravity_wrench(q_WT, self.mass_kg, self.com_T, self.gravity)

    def compensate(self, raw_T: ArrayLike, q_WT: ArrayLike) -> FloatArray:
        """Contact wrench ``(..., 6)`` in T from the raw reading and the sensor orientation."""
        raw = np.asarray(raw_T, dtype=np.float64)
        if raw.shape[-1:] != (6,):
            raise CalibrationError(f"compensate: raw wrench must be (..., 6), got {raw.shape}")
        return raw - self.load_wrench(q_WT)

    # ------------------------------------------------------------------ JSON

    def to_dict(self) -> dict:
        return {
            "format": FORMAT,
            "version": VERSION,
            "frame": "T (sensor), wrench applied by probe to patient, about T origin",
            "units": {"force": "N", "torque": "N m", "mass": "kg", "length": "m"},
            "bias": list(self.bias),
            "mass_kg": self.mass_kg,
            "com_T_m": list(self.com_T),
            "gravity_mps2": self.gravity,
            "fit": dict(self.fit),
        }

    @classmethod
    def from_dict(cls, d: object, where: str = "calibration") -> FtCalibration:
        if not isinstance(d, dict):
            raise CalibrationError(f"{where}: expected a JSON object")
        if d.get("format") != FORMAT:
            raise CalibrationError(f"{where}: 'format' must be {FORMAT!r}, got {d.get('format')!r}")
        if d.get("version") != VERSION:
            raise CalibrationError(f"{where}: unsupported version {d.get('version')!r}")
        for key in ("bias", "mass_kg", "com_T_m"):
            if key not in d:
                raise CalibrationError(f"{where}: missing {key!r}")
        fit = d.get("fit", {})
        if not isinstance(fit, dict):
            raise CalibrationError(f"{where}: 'fit' must be a JSON object")
        check_fit_quality(fit, where)
        try:
            return cls(
                bias=tuple(float(x) for x in d["bias"]),
                mass_kg=float(d["mass_kg"]),
                com_T=tuple(float(x) for x in d["com_T_m"]),  # type: ignore[arg-type]
                gravity=float(d.get("gravity_mps2", STANDARD_GRAVITY)),
                fit=dict(fit),
            )
        except CalibrationError as e:
            raise CalibrationError(f"{where}: {e}") from None
        except (TypeError, ValueError) as e:
            raise CalibrationError(f"{where}: bad value ({e})") from None

    def save(self, path: str | Path) -> None:
        p = Path(path)
        tmp = p.with_name(f".{p.name}.tmp")
        try:
            tmp.write_text(json.dumps(self.to_dict(), indent=2) + "\n")
            tmp.replace(p)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise

    @classmethod
    def load(cls, path: str | Path) -> FtCalibration:
        p = Path(path)
        try:
            d = json.loads(p.read_text())
        except FileNotFoundError:
            raise CalibrationError(f"{p}: no such calibration file") from None
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise CalibrationError(f"{p}: not valid JSON ({e})") from None
        except OSError as e:
            raise CalibrationError(f"{p}: cannot be read: {e.strerror}") from None
        return cls.from_dict(d, where=str(p))


_FIT_LIMITS = {
    "residual_rms_force_N": (MAX_CALIBRATION_RESIDUAL_FORCE_N, "N"),
    "residual_rms_torque_Nm": (MAX_CALIBRATION_RESIDUAL_TORQUE_NM, "N m"),
    "condition_number": (MAX_CALIBRATION_CONDITION, ""),
}


def check_fit_quality(fit: dict, where: str) -> None:
    """The fit diagnostics present in ``fit`` are finite and within the accepted ranges (residual
    RMS, condition number); raises ``CalibrationError``. A calibration whose poses did not
    determine it (collinear gravity directions: condition number inf) or whose samples were
    garbage (residual inf) is refused wherever it is read."""
    for key, (hi, unit) in _FIT_LIMITS.items():
        if key in fit:
            v = fit[key]
            check_range(v, f"{where}: fit.{key}", 0.0, hi, unit=unit, error=CalibrationError)


def _skew(v: FloatArray) -> FloatArray:
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    o = np.zeros_like(x)
    rows = [np.stack([o, -z, y], -1), np.stack([z, o, -x], -1), np.stack([-y, x, o], -1)]
    return np.stack(rows, -2)


def design_matrix(q_WT: ArrayLike, gravity: float = STANDARD_GRAVITY) -> FloatArray:
    """``(6N, 10)`` matrix A with ``raw = A x``, ``x = (bias (6), m, m c (3))``."""
    g = gravity_in_T(np.atleast_2d(np.asarray(q_WT, dtype=np.float64)), gravity)
    n = g.shape[0]
    A = np.zeros((n, 6, 10))
    A[:, :, :6] = np.eye(6)
    A[:, :3, 6] = -g
    A[:, 3:, 7:] = _skew(g)
    return A.reshape(6 * n, 10)


def pose_spread(q_WT: ArrayLike) -> tuple[float, float]:
    """Spread of the gravity directions seen in T: the two largest singular values of the centred
    unit directions (RMS distance from their mean along the two main axes; 0 = no variation).
    Both must be clearly positive for the fit to be identifiable."""
    g = gravity_in_T(np.atleast_2d(np.asarray(q_WT, dtype=np.float64)), 1.0)
    s = np.linalg.svd(g - g.mean(axis=0), compute_uv=False) / math.sqrt(g.shape[0])
    s = np.pad(s, (0, 3 - s.size))
    return float(s[0]), float(s[1])


def fit_calibration(
    q_WT: ArrayLike,
    raw_T: ArrayLike,
    *,
    gravity: float = STANDARD_GRAVITY,
    min_spread: float = 0.1,
    where: str = "calibration data",
) -> FtCalibration:
    """Fits bias, mass and centre of mass from static, contact-free readings.

    Args:
      q_WT: (N, 4) sensor orientations in W (w, x, y, z); several readings per pose are fine.
      raw_T: (N, 6) raw readings in T (N, N·m), already mapped by the sensor mounting.
      gravity: m/s², within ``drake_us.checks.GRAVITY_RANGE_MPS2`` (the Earth's surface).
      min_spread: the least accepted spread of the gravity direction in T along its two main axes
        (``pose_spread``; 0.1 ≈ tilting the probe about ±10° about two different axes), in (0, 1].
        Tilts of 30–60° in several directions give a well-conditioned fit. Whatever it is, the
        fit is also refused when its condition number exceeds
        ``drake_us.checks.MAX_CALIBRATION_CONDITION``.
    Raises:
      CalibrationError: shapes, non-finite values or readings beyond the sensor's range, fewer
        than 3 samples, poses not diverse enough, an ill-conditioned fit, a fitted mass that is not
        positive (usually the mounting sign is wrong) or not plausible, a residual too large.
    """
    q = np.asarray(q_WT, dtype=np.float64)
    w = np.asarray(raw_T, dtype=np.float64)
    if q.ndim != 2 or q.shape[1] != 4:
        raise CalibrationError(f"{where}: orientations must be (N, 4) quaternions, got {q.shape}")
    if w.shape != (q.shape[0], 6):
        raise CalibrationError(f"{where}: wrenches must be ({q.shape[0]}, 6), got {w.shape}")
    check_range(gravity, "gravity", *GRAVITY_RANGE_MPS2, unit="m/s^2", error=CalibrationError)
    check_range(min_spread, "min_spread", 0.0, 1.0, lo_open=True, error=CalibrationError)
    bad = ~(np.all(np.isfinite(q), axis=1) & np.all(np.isfinite(w), axis=1))
    if bad.any():
        raise CalibrationError(f"{where}: non-finite values in sample(s) {np.flatnonzero(bad)[:5]}")
    check_wrench(w, f"{where}: sample", error=CalibrationError)
    norms = np.linalg.norm(q, axis=1)
    if np.any(np.abs(norms - 1) > 0.05):
        i = int(np.argmax(np.abs(norms - 1)))
        raise CalibrationError(f"{where}: sample {i} quaternion norm {norms[i]:.3f} is not ~1")
    if q.shape[0] < 3:
        raise CalibrationError(f"{where}: need at least 3 static poses, got {q.shape[0]}")
    s1, s2 = pose_spread(q)
    if s2 < min_spread:
        raise CalibrationError(
            f"{where}: poses not diverse enough (gravity-direction spread {s1:.3f}, {s2:.3f} < "
            f"{min_spread}): tilt the probe by 30-60 degrees about at least two different axes"
        )
    A = design_matrix(q, gravity)
    b = w.reshape(-1)
    x, *_ = np.linalg.lstsq(A, b, rcond=None)
    mass = float(x[6])
    if mass <= 0:
        raise CalibrationError(
            f"{where}: fitted mass {mass:.4g} kg is not positive; the sensor's sign or axes "
            "(SensorMounting) are probably wrong, or the probe touched something"
        )
    res = (b - A @ x).reshape(-1, 6)
    sv = np.linalg.svd(A, compute_uv=False)
    cond = float(sv[0] / sv[-1]) if sv[-1] > 0 else math.inf
    if not cond <= MAX_CALIBRATION_CONDITION:
        raise CalibrationError(
            f"{where}: the poses do not determine the calibration (condition number {cond:.3g} "
            f"> {MAX_CALIBRATION_CONDITION:g}): tilt the probe by 30-60 degrees about at least "
            "two different axes"
        )
    check_range(mass, f"{where}: fitted mass", 0.0, MAX_PROBE_MASS_KG, lo_open=True, unit="kg",
                error=CalibrationError)
    fit = {
        "n_samples": int(q.shape[0]),
        "residual_rms_force_N": float(np.sqrt(np.mean(res[:, :3] ** 2))),
        "residual_rms_torque_Nm": float(np.sqrt(np.mean(res[:, 3:] ** 2))),
        "pose_spread": [s1, s2],
        "condition_number": cond,
    }
    check_fit_quality(fit, where)
    try:
        return FtCalibration(
            bias=tuple(x[:6]), mass_kg=mass, com_T=tuple(x[7:] / mass), gravity=gravity, fit=fit
        )
    except CalibrationError as e:
        raise CalibrationError(f"{where}: the fit is not plausible: {e}") from None


def calibration_poses(tilt_deg: float = 45.0) -> FloatArray:
    """A recommended set of 6 static orientations q_WT: vertical (T's +z down), then tilted by
    ``tilt_deg`` about ±x and ±y, and rotated 90° about the beam axis while tilted."""

    down = quat_from_axis_angle([1.0, 0.0, 0.0], math.pi)  # T's +z along world -z
    t = math.radians(tilt_deg)
    tilts: Sequence[tuple[Sequence[float], float]] = [
        ([1, 0, 0], 0.0), ([1, 0, 0], t), ([1, 0, 0], -t), ([0, 1, 0], t), ([0, 1, 0], -t)
    ]
    out = [quat_multiply(quat_from_axis_angle(ax, a), down) for ax, a in tilts]
    spin = quat_from_axis_angle([0, 0, 1], math.pi / 2)
    out.append(quat_multiply(quat_multiply(quat_from_axis_angle([1, 0, 0], t), down), spin))
    return np.array(out)
