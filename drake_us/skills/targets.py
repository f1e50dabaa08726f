"""What the skill predicts: the paper's absolute ``w`` or a forward-looking relative target.

The paper's node is ``(v_t, w_t)`` with ``w_t = (q_SP(t), f(t))``: the orientation and wrench a
sonographer holds *while* the image looks like ``v_t``. In closed loop that is a near fixed point
(docs/examination.md). The ``relative`` target looks ahead by a horizon ``H`` (s) and is expressed
in the probe frame at ``t``::

    w_rel(t) = (q_rel, f(t + H)),   q_rel = q_SP(t)⁻¹ ⊗ q_SP(t + H)   (canonical, w >= 0)

so ``q_SP(t + H) = q_SP(t) ⊗ q_rel``: the rotation the sonographer makes over the next ``H`` s,
in the probe's own axes (turn about the beam, fan about the array, rock about the elevation), and
the wrench (N, N·m in T) it will apply then. The node stays 50-D (40 + 4 + 6), so the GMM, GMR
and m-sigma machinery are unchanged; in the loop the policy composes
``q_SP_target = q_SP_measured ⊗ q_rel`` (``drake_us.systems.skills.SkillPolicySystem``).
Because ``q_rel`` is relative, it does not depend on the reference the recorded orientations are
measured from (a rotation applied on the left of every ``q_SP`` cancels).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from drake_us.geometry import quat_canonical, quat_multiply, quat_relative

#: The target kinds (``SkillModel.target``): the paper's ``absolute`` w, or ``relative``.
TARGETS = ("absolute", "relative")
#: Horizons (s) a relative target may look ahead.
MAX_HORIZON_S = 10.0


class TargetError(ValueError):
    """Bad target kind, horizon or data for the target construction."""


def check_target(kind: str, horizon_s: float | None) -> tuple[str, float | None]:
    """``(kind, horizon_s)`` validated: ``absolute`` has no horizon (None); ``relative`` needs
    ``0 < horizon_s <= MAX_HORIZON_S`` (s)."""
    if kind not in TARGETS:
        raise TargetError(f"target {kind!r}: choose from {', '.join(TARGETS)}")
    if kind == "absolute":
        if horizon_s is not None:
            raise TargetError("target 'absolute' takes no horizon (horizon_s must be None)")
        return kind, None
    if isinstance(horizon_s, bool) or not isinstance(horizon_s, (int, float)) or not (
            np.isfinite(horizon_s) and 0 < horizon_s <= MAX_HORIZON_S):
        raise TargetError(f"target 'relative': horizon_s must be in (0, {MAX_HORIZON_S}] s, "
                          f"got {horizon_s!r}")
    return kind, float(horizon_s)


def horizon_frames(horizon_s: float, rate_hz: float) -> int:
    """The horizon in frames at ``rate_hz`` (rounded; at least 1)."""
    if not (np.isfinite(rate_hz) and rate_hz > 0):
        raise TargetError(f"frame rate must be positive, got {rate_hz!r} Hz")
    return max(1, int(round(float(horizon_s) * float(rate_hz))))


def relative_targets(W: ArrayLike, episode: ArrayLike, horizon: int
                     ) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """The relative targets of a sequence of frames.

    Args:
      W: ``[N, 10]`` ``(q_SP (w, x, y, z), wrench (6))`` per frame, frames of each episode
        consecutive and in time order (as ``load_split_arrays`` returns them).
      episode: ``[N]`` episode id per frame.
      horizon: look-ahead in frames (>= 1).

    Returns ``(rows, W_rel)``: the frames ``t`` whose ``t + horizon`` lies in the same episode,
    and ``[len(rows), 10]`` targets ``(q_SP(t)⁻¹ ⊗ q_SP(t + horizon), wrench(t + horizon))``,
    quaternion canonical.
    """
    W = np.asarray(W, dtype=np.float64)
    ep = np.asarray(episode)
    if W.ndim != 2 or W.shape[1] != 10 or ep.shape != (W.shape[0],):
        raise TargetError(f"relative_targets: W must be [N, 10] and episode [N], got "
                          f"{W.shape} and {ep.shape}")
    if isinstance(horizon, bool) or int(horizon) != horizon or horizon < 1:
        raise TargetError(f"relative_targets: horizon must be an integer >= 1, got {horizon!r}")
    h = int(horizon)
    n = W.shape[0]
    if n <= h:
        return np.zeros(0, np.int64), np.zeros((0, 10))
    rows = np.flatnonzero(ep[:-h] == ep[h:]).astype(np.int64)
    q_rel = quat_canonical(quat_relative(W[rows, :4], W[rows + h, :4]))
    return rows, np.concatenate([q_rel, W[rows + h, 4:]], axis=1)


def compose_target(q_SP_measured: ArrayLike, q_rel: ArrayLike) -> NDArray[np.float64]:
    """``q_SP_target = q_SP_measured ⊗ q_rel`` (both (w, x, y, z); normalised, canonical)."""
    q = np.asarray(q_SP_measured, dtype=np.float64)
    r = np.asarray(q_rel, dtype=np.float64)
    for name, a in (("q_SP_measured", q), ("q_rel", r)):
        nrm = np.linalg.norm(a, axis=-1)
        if a.shape[-1] != 4 or not np.all(np.isfinite(a)) or np.any(nrm < 1e-9):
            raise TargetError(f"compose_target: {name} must be finite non-zero quaternions, "
                              f"got {a!r}")
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    r = r / np.linalg.norm(r, axis=-1, keepdims=True)
    return quat_canonical(quat_multiply(q, r))
