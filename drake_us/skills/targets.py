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

The ``goal`` target is the rotation to where the demonstration *settles*: its longest still hold
(``still_hold``: the sonographer freezing the standard plane), found from the recorded
orientations alone::

    w_goal(t) = (q_SP(t)⁻¹ ⊗ q_SP(hold), f(hold))   for the frames up to the hold's end

so in the loop (composed like ``relative``) the probe turns toward the held view and stays there
(``q_rel`` → identity at the hold). Frames after the hold (the sweeps) are not goal nodes.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from drake_us.geometry import quat_canonical, quat_multiply, quat_relative

#: The target kinds (``SkillModel.target``): the paper's ``absolute`` w, ``relative`` (over a
#: horizon) or ``goal`` (to the demonstration's longest still hold).
TARGETS = ("absolute", "relative", "goal")
#: The kinds composed with the measured pose in the loop (``q_SP_measured ⊗ q_rel``).
COMPOSED = ("relative", "goal")
#: ``still_hold`` defaults: a frame is still when the probe turns slower than this (deg/s, over
#: a 1 s window), and a hold lasts at least this long (s).
STILL_DEG_S = 3.0
MIN_HOLD_S = 1.5
#: Horizons (s) a relative target may look ahead.
MAX_HORIZON_S = 10.0


class TargetError(ValueError):
    """Bad target kind, horizon or data for the target construction."""


def check_target(kind: str, horizon_s: float | None) -> tuple[str, float | None]:
    """``(kind, horizon_s)`` validated: ``absolute`` has no horizon (None); ``relative`` needs
    ``0 < horizon_s <= MAX_HORIZON_S`` (s)."""
    if kind not in TARGETS:
        raise TargetError(f"target {kind!r}: choose from {', '.join(TARGETS)}")
    if kind in ("absolute", "goal"):
        if horizon_s is not None:
            raise TargetError(f"target {kind!r} takes no horizon (horizon_s must be None)")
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


def still_hold(q: ArrayLike, rate_hz: float, still_deg_s: float = STILL_DEG_S,
               min_hold_s: float = MIN_HOLD_S) -> tuple[int, int] | None:
    """The longest still run ``[start, stop)`` of one demonstration's orientations ``q [N, 4]``
    (frames at ``rate_hz``), or None when no run lasts ``min_hold_s``.

    A frame is still when the geodesic angle between the orientations half a second before and
    after it, over that second, is below ``still_deg_s`` (deg/s): the window averages the hand's
    tremor out (~0.3°, frame to frame). A run from the first frame on is the protocol's
    alignment, not a view the sonographer settled on: it is skipped. Ties go to the earliest run.
    """
    q = np.asarray(q, dtype=np.float64)
    if q.ndim != 2 or q.shape[1] != 4 or not np.all(np.isfinite(q)):
        raise TargetError(f"still_hold: q must be finite [N, 4], got {q.shape}")
    if not (np.isfinite(rate_hz) and rate_hz > 0 and still_deg_s > 0 and min_hold_s > 0):
        raise TargetError(f"still_hold: rate_hz {rate_hz}, still_deg_s {still_deg_s} and "
                          f"min_hold_s {min_hold_s} must be positive")
    n = q.shape[0]
    half = max(1, int(round(0.5 * rate_hz)))
    if n < 2 * half + 1:
        return None
    a, b = q[: n - 2 * half], q[2 * half:]
    dot = np.abs(np.sum(a * b, axis=1)) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))
    speed = np.degrees(2.0 * np.arccos(np.clip(dot, 0.0, 1.0))) * rate_hz / (2 * half)
    still = np.zeros(n, bool)
    still[half: n - half] = speed < still_deg_s
    edges = np.flatnonzero(np.diff(np.r_[0, still.astype(np.int8), 0]))
    starts, stops = edges[0::2], edges[1::2]
    keep = starts > half  # not the alignment at the start
    starts, stops = starts[keep], stops[keep]
    if starts.size == 0:
        return None
    k = int(np.argmax(stops - starts))
    if (stops[k] - starts[k]) < min_hold_s * rate_hz:
        return None
    return int(starts[k]), int(stops[k])


def goal_targets(W: ArrayLike, episode: ArrayLike, rate_hz: float,
                 still_deg_s: float = STILL_DEG_S, min_hold_s: float = MIN_HOLD_S
                 ) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """The goal targets of a sequence of frames (``W [N, 10]``, ``episode [N]`` as for
    ``relative_targets``): for each episode with a ``still_hold``, its frames up to the hold's
    end, each with ``(q_SP(t)⁻¹ ⊗ q_hold, wrench_hold)``; ``q_hold`` the hold's middle frame,
    ``wrench_hold`` the hold's median wrench. Episodes without a hold give no nodes.

    Returns ``(rows, W_goal)`` like ``relative_targets``.
    """
    W = np.asarray(W, dtype=np.float64)
    ep = np.asarray(episode)
    if W.ndim != 2 or W.shape[1] != 10 or ep.shape != (W.shape[0],):
        raise TargetError(f"goal_targets: W must be [N, 10] and episode [N], got {W.shape} and "
                          f"{ep.shape}")
    rows, out = [], []
    bounds = np.flatnonzero(np.r_[True, ep[1:] != ep[:-1], True])
    for s0, s1 in zip(bounds[:-1], bounds[1:]):
        hold = still_hold(W[s0:s1, :4], rate_hz, still_deg_s, min_hold_s)
        if hold is None:
            continue
        a, b = hold
        r = np.arange(s0, s0 + b)
        q_hold = W[s0 + (a + b - 1) // 2, :4]
        f_hold = np.median(W[s0 + a:s0 + b, 4:], axis=0)
        q_rel = quat_canonical(quat_relative(W[r, :4], np.broadcast_to(q_hold, (r.size, 4))))
        rows.append(r)
        out.append(np.concatenate([q_rel, np.broadcast_to(f_hold, (r.size, 6))], axis=1))
    if not rows:
        return np.zeros(0, np.int64), np.zeros((0, 10))
    return np.concatenate(rows).astype(np.int64), np.concatenate(out)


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
