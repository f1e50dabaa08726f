"""Smoothing of the skill policy's targets before the MPC (pure numpy; no Drake).

The policy predicts a new ``(q_SP*, fz*)`` at the image rate (10 Hz). Fed to the 100 Hz MPC as a
staircase, every step would be a jump in the force and orientation references, and an adapted
prediction (replaced by a component mean) can jump further still. ``target_filter_step`` turns
the staircase into a smooth, rate-limited signal, one control tick at a time:

* orientation: a first-order slerp toward the target (time constant ``orientation_time_constant``)
  whose angular step is capped at ``max_orientation_rate · dt``;
* force: a first-order low-pass toward the target (``force_time_constant``) whose step is capped
  at ``max_force_rate · dt``.

The state is a 5-vector ``[qw, qx, qy, qz, fz]`` (unit quaternion, w >= 0; N), so it lives in a
Drake context. Units SI: s, rad/s, N, N/s.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from drake_us.control import kernels
from drake_us.control.config import TargetFilterConfig
from drake_us.geometry import quat_canonical, quat_normalize

FloatArray = NDArray[np.float64]

STATE_SIZE = 5


def _canonical(q: FloatArray) -> FloatArray:
    return quat_canonical(quat_normalize(q))


def filter_state(q_SP: ArrayLike, fz: float) -> FloatArray:
    """The filter state holding ``(q_SP, fz)`` (quaternion normalised and made canonical)."""
    q = np.asarray(q_SP, dtype=np.float64).reshape(4)
    return np.concatenate([_canonical(q), [float(fz)]])


def slerp_toward(q0: ArrayLike, q1: ArrayLike, fraction: float, max_angle: float) -> FloatArray:
    """Unit quaternion ``fraction`` of the way from ``q0`` to ``q1`` along the shorter arc, the
    rotation angle of the step capped at ``max_angle`` (rad). Both inputs unit, (w, x, y, z);
    the result canonical (``kernels.slerp_toward``, which the filter step uses)."""
    return kernels.slerp_toward(np.asarray(q0, dtype=np.float64).reshape(4),
                                np.asarray(q1, dtype=np.float64).reshape(4), float(fraction),
                                float(max_angle))


def target_filter_step(
    state: ArrayLike, q_target: ArrayLike, fz_target: float, dt: float,
    config: TargetFilterConfig,
) -> FloatArray:
    """One tick of length ``dt`` (s) toward ``(q_target, fz_target)``; returns the new state.

    A non-finite or zero-norm target returns the state unchanged (the caller's supervisor flags
    it); the result is always a unit canonical quaternion and a finite force.
    """
    x = np.asarray(state, dtype=np.float64).reshape(STATE_SIZE)
    qt = np.asarray(q_target, dtype=np.float64).reshape(4)
    fz_t = float(fz_target)
    if not (np.isfinite(qt).all() and math.isfinite(fz_t) and float(qt @ qt) > 1e-18):
        return x.copy()
    c = config
    # compiled: slerp_toward and the rate-limited force step (the controller calls this every
    # 10 ms tick)
    return kernels.target_filter_step(
        x, qt, fz_t, 1.0 - math.exp(-dt / c.orientation_time_constant),
        c.max_orientation_rate * dt, 1.0 - math.exp(-dt / c.force_time_constant),
        c.max_force_rate * dt)
