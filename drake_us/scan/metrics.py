"""Metrics of a closed-loop scan (pure numpy/scipy; no Drake).

All inputs are time series sampled by the run (``drake_us.scan.run``): control-rate signals
(100 Hz) and image-rate signals (10 Hz). Units SI, degrees only in the reported orientation
errors. The scan phase is ``drake_us.control.Phase.SCAN``.

Definitions (reported in ``metrics.json``):

* ``force_rmse_N``: RMS of (true normal force − the MPC's force target) over scan-phase ticks.
  The true force is the station's noise-free F/T reading (``ft.wrench_T_true``); the target is
  the supervisor's, after target smoothing and clipping. ``force_rmse_vs_policy_N`` uses the raw
  policy target (clipped to the same range) instead: it includes the smoothing lag.
* ``orientation_rmse_deg``: RMS geodesic angle 2·acos|⟨q, q*⟩| between the measured probe
  orientation and the MPC's target, scan-phase ticks (``..._vs_policy_deg``: the raw policy's).
* ``max_force_N``: maximum true normal force over the whole run (and ``max_force_measured_N``).
* ``contact_fraction``: scan-phase ticks with true normal force > ``contact_force_N`` (0.5 N).
* ``kidney_visible_fraction``: scan-phase frames whose label map shows kidney in more than
  ``KIDNEY_VISIBLE`` (2 %) of the in-sector coupled pixels.
* ``adapted_fraction``: scan-phase predictions judged unstable (replaced by a component mean).
* ``policy_fps``: 1 / median wall time of encoder + policy per image (batch of one).
* ``distribution_distance``: energy distance between the closed-loop scan-phase ``w = (q, f)``
  at the image rate and the volunteer's demonstrations (after their alignment phase), each of
  the 10 dimensions standardised by the demonstrations' spread; with the same distance between
  each demonstration and the others as a reference scale.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from drake_us.geometry import quat_geodesic_deg

FloatArray = NDArray[np.float64]

#: A frame shows the kidney when more than this fraction of its coupled sector is kidney.
KIDNEY_VISIBLE = 0.02
SCAN_PHASE = 2


def rmse(a: ArrayLike, b: ArrayLike) -> float:
    """Root mean square of a − b (NaN for empty input)."""
    d = np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64)
    return float(np.sqrt(np.mean(d * d))) if d.size else float("nan")


def geodesic_deg(q1: ArrayLike, q2: ArrayLike) -> FloatArray:
    """Row-wise geodesic angle (deg) between quaternions [N, 4] (w, x, y, z): the project's
    ``quat_geodesic_deg``, with NaN for rows a log has no valid quaternion in (NaN or zero)."""
    a, b = np.broadcast_arrays(np.asarray(q1, dtype=np.float64).reshape(-1, 4),
                               np.asarray(q2, dtype=np.float64).reshape(-1, 4))
    ok = (np.isfinite(a).all(1) & np.isfinite(b).all(1)
          & (np.linalg.norm(a, axis=1) > 0) & (np.linalg.norm(b, axis=1) > 0))
    out = np.full(a.shape[0], np.nan)
    if ok.any():
        out[ok] = quat_geodesic_deg(a[ok], b[ok])
    return out


def _pairwise(X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """Euclidean distances [n, m] between rows (scipy.spatial costs ~0.5 s of start-up)."""
    d2 = (X * X).sum(1)[:, None] + (Y * Y).sum(1)[None, :] - 2.0 * (X @ Y.T)
    d = np.sqrt(np.maximum(d2, 0.0))
    if X is Y:
        np.fill_diagonal(d, 0.0)  # exact zeros, not the expansion's rounding
    return d


def energy_distance(X: ArrayLike, Y: ArrayLike, max_points: int = 1500, seed: int = 0) -> float:
    """Energy distance 2E|X−Y| − E|X−X'| − E|Y−Y'| (Euclidean; ≥ 0, 0 iff equal in law).

    Each sample is thinned evenly to at most ``max_points`` rows (deterministic for ``seed``).
    """
    rng = np.random.default_rng(seed)

    def thin(a):
        a = np.asarray(a, dtype=np.float64)
        if a.shape[0] > max_points:
            a = a[np.sort(rng.choice(a.shape[0], max_points, replace=False))]
        return a

    X, Y = thin(X), thin(Y)
    if X.shape[0] < 2 or Y.shape[0] < 2:
        return float("nan")
    xy = _pairwise(X, Y).mean()
    xx = _pairwise(X, X).sum() / (X.shape[0] * (X.shape[0] - 1))
    yy = _pairwise(Y, Y).sum() / (Y.shape[0] * (Y.shape[0] - 1))
    return float(max(2.0 * xy - xx - yy, 0.0))


def distribution_distance(w_loop: ArrayLike, demos: list[ArrayLike]) -> dict:
    """Energy distance between closed-loop ``w`` [N, 10] and the demonstrations' (a list of
    [T_i, 10]), standardised by the demonstrations' per-dimension std (floored at 1e-3 of the
    largest). ``reference`` is the mean distance of each demonstration to the others (NaN
    with one demonstration): a closed loop "like another demonstration" scores about that."""
    D = [np.asarray(d, dtype=np.float64) for d in demos if len(d) > 1]
    if not D:
        raise ValueError("distribution_distance: no demonstration with 2 or more frames")
    allD = np.concatenate(D)
    mu = allD.mean(0)
    sd = allD.std(0)
    sd = np.maximum(sd, 1e-3 * sd.max() + 1e-12)
    z = lambda a: (np.asarray(a, dtype=np.float64) - mu) / sd  # noqa: E731
    dist = energy_distance(z(w_loop), z(allD))
    ref = []
    if len(D) > 1:
        for i in range(len(D)):
            rest = np.concatenate([D[j] for j in range(len(D)) if j != i])
            ref.append(energy_distance(z(D[i]), z(rest)))
    return {"energy_distance": dist,
            "reference_between_demos": float(np.mean(ref)) if ref else float("nan"),
            "n_closed_loop": int(np.asarray(w_loop).shape[0]), "n_demo_frames": int(len(allD)),
            "n_demos": len(D)}


def scan_metrics(control: dict, frames: dict, *, contact_force_N: float = 0.5,
                 fz_clip: tuple[float, float] = (2.0, 22.0)) -> dict:
    """The tracking metrics from the control-rate ``control`` and image-rate ``frames`` logs.

    ``control`` keys (arrays over ticks): ``phase``, ``wrench_true`` [N, 6], ``wrench`` [N, 6]
    (measured), ``target_fz``, ``quat`` [N, 4] (measured q_SP), ``target_quat`` [N, 4],
    ``policy_quat`` [N, 4], ``policy_fz``. ``frames`` keys (over images): ``phase``,
    ``kidney_fraction``, ``stable`` (policy verdict at that image).
    """
    ph = np.asarray(control["phase"]).round().astype(int)
    scan = ph == SCAN_PHASE
    fz_true = np.asarray(control["wrench_true"])[:, 2]
    fz_meas = np.asarray(control["wrench"])[:, 2]
    out: dict = {"scan_ticks": int(scan.sum()), "force_source": "true"}
    if fz_true.size and not np.isfinite(fz_true).any():
        # Hardware has no ground-truth wrench (NaN): the force figures use the F/T reading.
        fz_true, out["force_source"] = fz_meas, "measured"
    tfz = np.asarray(control["target_fz"])
    pfz = np.clip(np.asarray(control["policy_fz"]), *fz_clip)
    out["force_rmse_N"] = rmse(fz_true[scan], tfz[scan])
    out["force_rmse_measured_N"] = rmse(fz_meas[scan], tfz[scan])
    out["force_rmse_vs_policy_N"] = rmse(fz_true[scan], pfz[scan])
    q = np.asarray(control["quat"])
    if scan.any():
        e = geodesic_deg(q[scan], np.asarray(control["target_quat"])[scan])
        ep = geodesic_deg(q[scan], np.asarray(control["policy_quat"])[scan])
        out["orientation_rmse_deg"] = float(np.sqrt(np.mean(e * e)))
        out["orientation_rmse_vs_policy_deg"] = float(np.sqrt(np.mean(ep * ep)))
        out["contact_fraction"] = float(np.mean(fz_true[scan] > contact_force_N))
        out["mean_force_scan_N"] = float(fz_true[scan].mean())
    else:
        for k in ("orientation_rmse_deg", "orientation_rmse_vs_policy_deg", "contact_fraction",
                  "mean_force_scan_N"):
            out[k] = float("nan")
    out["max_force_N"] = float(fz_true.max()) if fz_true.size else float("nan")
    out["max_force_measured_N"] = float(fz_meas.max()) if fz_meas.size else float("nan")
    fph = np.asarray(frames["phase"]).round().astype(int)
    fscan = fph == SCAN_PHASE
    kf = np.asarray(frames["kidney_fraction"], dtype=np.float64)
    out["scan_frames"] = int(fscan.sum())
    out["kidney_visible_fraction"] = float(np.mean(kf[fscan] > KIDNEY_VISIBLE)) \
        if fscan.any() else float("nan")
    st = np.asarray(frames["stable"], dtype=np.float64)
    out["adapted_fraction"] = float(np.mean(st[fscan] < 0.5)) if fscan.any() else float("nan")
    return out
