"""Safety supervisor: the explicit phase state machine around the hybrid force/orientation MPC.

Phases (``Phase``)::

    APPROACH ──contact──▶ ALIGN ──align_duration──▶ SCAN ──scan_duration/stop──▶ RETRACT ─▶ DONE
        │                   │                        │                            ▲
        └──────── fault ────┴────────────────────────┴──▶ HOLD ──hold_duration────┘
                                 (over-force skips HOLD and retracts at once)

* APPROACH: force-controlled descent along the probe axis: speed ``approach_speed`` scaled down
  linearly as the measured force rises toward ``approach_force``, until the force reaches
  ``contact_force`` (< ``approach_force``, so the switch happens while still moving), holding
  the start orientation (``hold_quat`` of the initial state: identity, the vertical start pose
  of the demonstrations, unless the episode starts from another placement).
* ALIGN: hold the start orientation at ``align_force`` for ``align_duration`` (3–5 s in the
  demonstrations).
* SCAN: the skill policy's orientation and normal force are the targets (normalised, canonical,
  force clipped to ``[contact_force, force_limit − force_margin]``).
* RETRACT: velocity mode, ``−retract_speed`` along the probe axis, orientation frozen; DONE once
  the force has stayed below ``contact_lost_force`` for ``retract_clear_time`` (or after
  ``retract_timeout``).
* HOLD (fault): velocity mode with zero normal speed and the orientation frozen where the fault
  happened, for ``hold_duration``; then RETRACT. Faults latch: the reason stays in the state.
* DONE: hold position.

Faults (``Fault``): measured normal force above ``force_limit`` (→ RETRACT at once), contact lost
in ALIGN/SCAN, a stale F/T reading (any active phase: older than ``ft_timeout``, or, with
``ft_stuck_time`` set, the same six values for that long — a stuck sensor), a stale image (SCAN),
a non-finite value in any input, and an approach that finds no contact in time. Every hold and
retract command keeps the MPC's force constraint active and never asks for more force, so no
fault response can push the force over the limit.

``supervisor_step(state, inputs, config)`` is a pure function; ``SafetySupervisor`` wraps it with
the event log. The state is a small frozen dataclass that converts to and from a 12-vector for a
Drake context (``SupervisorState.to_vector`` / ``from_vector``).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field, replace
from enum import IntEnum

import numpy as np
from numpy.typing import NDArray

from drake_us.control.config import SupervisorConfig
from drake_us.control.kernels import unit_canonical
from drake_us.geometry import quat_conjugate, quat_from_axis_angle, quat_multiply

FloatArray = NDArray[np.float64]

_log = logging.getLogger(__name__)

_IDENTITY = (1.0, 0.0, 0.0, 0.0)


class Phase(IntEnum):
    APPROACH = 0
    ALIGN = 1
    SCAN = 2
    RETRACT = 3
    HOLD = 4
    DONE = 5


class Fault(IntEnum):
    NONE = 0
    OVER_FORCE = 1
    CONTACT_LOST = 2
    STALE_FT = 3
    STALE_IMAGE = 4
    NON_FINITE = 5
    APPROACH_TIMEOUT = 6


#: The codes' members by value (both enums number from 0 without gaps).
_PHASES = tuple(Phase)
_FAULTS = tuple(Fault)
assert all(int(p) == i for i, p in enumerate(_PHASES)) and all(
    int(f) == i for i, f in enumerate(_FAULTS))


@dataclass(frozen=True)
class SupervisorState:
    """Phase, latched fault and timers (s, the caller's clock); NaN marks an unset time."""

    phase: Phase = Phase.APPROACH
    fault: Fault = Fault.NONE
    phase_start_s: float = 0.0
    #: Since when the force has been below contact_lost_force (NaN: it is not).
    low_force_since_s: float = float("nan")
    #: Orientation held in APPROACH/ALIGN (the start orientation) and frozen for HOLD/RETRACT/DONE,
    #: (w, x, y, z).
    hold_quat: tuple[float, float, float, float] = _IDENTITY
    stop_requested: bool = False
    #: Fingerprint of the last F/T reading and since when it has repeated exactly (NaN: unset);
    #: a stuck sensor repeats its six values, a live one's noise never does.
    ft_fingerprint: float = float("nan")
    ft_repeat_since_s: float = float("nan")

    SIZE = 12

    def to_vector(self) -> FloatArray:
        return np.array(
            [
                float(self.phase),
                float(self.fault),
                self.phase_start_s,
                self.low_force_since_s,
                *self.hold_quat,
                float(self.stop_requested),
                0.0,  # reserved
                self.ft_fingerprint,
                self.ft_repeat_since_s,
            ]
        )

    @classmethod
    def from_vector(cls, x: FloatArray) -> SupervisorState:
        a = np.asarray(x, dtype=np.float64).reshape(-1)
        if a.shape != (cls.SIZE,):
            raise ValueError(
                f"SupervisorState.from_vector: expected {cls.SIZE} values, got {a.shape}"
            )
        v = a.tolist()  # Python floats: one conversion for the twelve reads below
        try:
            ip, jf = int(round(v[0])), int(round(v[1]))
            if not (0 <= ip < len(_PHASES) and 0 <= jf < len(_FAULTS)):
                raise ValueError("out of range")
        except ValueError as err:
            raise ValueError(f"SupervisorState.from_vector: bad phase/fault code in {a}") from err
        return cls(_PHASES[ip], _FAULTS[jf], v[2], v[3], (v[4], v[5], v[6], v[7]), v[8] > 0.5,
                   v[10], v[11])


@dataclass(frozen=True)
class SupervisorInputs:
    """One tick's inputs (s, N, wxyz). Stamps are on the same clock as ``t``."""

    t: float
    #: Latest F/T wrench (fx, fy, fz, tx, ty, tz) in T and when it was measured.
    wrench_T: FloatArray
    wrench_stamp_s: float
    #: Current probe orientation q_SP (wxyz), frozen into HOLD/RETRACT.
    q_SP_measured: FloatArray
    #: When the latest image arrived (checked in SCAN only; NaN: none yet).
    image_stamp_s: float = float("nan")
    #: The skill policy's prediction (SCAN only): orientation q_SP (wxyz) and normal force (N).
    policy_quat: FloatArray | None = None
    policy_fz: float | None = None
    #: Anything else the caller wants checked for NaN (joint positions, velocities, ...).
    extra: FloatArray | None = None


@dataclass(frozen=True)
class ControlCommand:
    """What the MPC should do this tick (maps onto ``HybridForceOrientationMpc.step``)."""

    phase: Phase
    fault: Fault
    #: Target q_SP (wxyz) and normal force (N, used in force mode).
    q_SP_target: FloatArray
    fz_target: float
    #: None: force mode. A number: velocity mode along the probe axis (m/s, + into the body).
    normal_velocity: float | None
    #: Per-tick cap on the normal speed (m/s) or None.
    max_normal_speed: float | None = None


@dataclass(frozen=True)
class SupervisorEvent:
    """A phase transition, for the log."""

    t: float
    from_phase: Phase
    to_phase: Phase
    fault: Fault
    message: str = field(default="")


def _as_vector(x) -> FloatArray:
    """x as a 1-D float64 array (itself when it already is one)."""
    if type(x) is np.ndarray and x.ndim == 1 and x.dtype == np.float64:
        return x
    return np.asarray(x, dtype=float).reshape(-1)


def _finite(x) -> bool:
    """Not None and every value finite (a sum of squares: NaN or inf anywhere, or a value
    beyond 1e150, makes it non-finite)."""
    if x is None:
        return False
    if isinstance(x, (float, int)):
        return math.isfinite(x)
    a = _as_vector(x)
    return math.isfinite(float(a @ a))


def _norm(x) -> float:
    a = _as_vector(x)
    return math.sqrt(float(a @ a))


#: Weights of the F/T fingerprint: distinct irrationals, so that two different readings share a
#: fingerprint only by a coincidence of measure zero.
_FINGERPRINT = np.sqrt(np.array([2.0, 3.0, 5.0, 7.0, 11.0, 13.0]))


def _fingerprint(w: FloatArray) -> float:
    return float(np.dot(w, _FINGERPRINT))


def _unit_canonical(q: FloatArray) -> tuple[float, float, float, float]:
    """q/‖q‖ with w ≥ 0 (``drake_us.geometry.quat_canonical``'s sign rule); ‖q‖ > 0 checked by
    the caller."""
    return tuple(unit_canonical(np.asarray(q, dtype=np.float64).reshape(4)).tolist())


def _detect_fault(
    state: SupervisorState, inp: SupervisorInputs, cfg: SupervisorConfig
) -> tuple[Fault, str]:
    """The fault this tick reveals (NONE if none), and a message."""
    active = state.phase in (Phase.APPROACH, Phase.ALIGN, Phase.SCAN)
    w = _as_vector(inp.wrench_T)
    scan = state.phase == Phase.SCAN
    if w.shape != (6,) or not (
        _finite(inp.t) and _finite(inp.wrench_stamp_s) and _finite(w)
        and _finite(inp.q_SP_measured)
        and (not scan or (_finite(inp.policy_quat) and _finite(inp.policy_fz)))
        and (inp.extra is None or _finite(inp.extra))
    ):
        return Fault.NON_FINITE, "non-finite or missing input"
    if not _norm(inp.q_SP_measured) > 1e-9 or (
        state.phase == Phase.SCAN and not _norm(inp.policy_quat) > 1e-9
    ):
        return Fault.NON_FINITE, "zero-norm quaternion"
    fz = float(w[2])
    if fz > cfg.force_limit:
        return Fault.OVER_FORCE, f"fz = {fz:.2f} N > limit {cfg.force_limit:.2f} N"
    if not active:
        return Fault.NONE, ""
    age = inp.t - inp.wrench_stamp_s
    if age > cfg.ft_timeout:
        return Fault.STALE_FT, f"F/T reading {age * 1e3:.0f} ms old > {cfg.ft_timeout * 1e3:.0f} ms"
    if cfg.ft_stuck_time is not None and math.isfinite(state.ft_repeat_since_s):
        same = inp.t - state.ft_repeat_since_s
        if same >= cfg.ft_stuck_time:
            return Fault.STALE_FT, f"F/T reading unchanged for {same * 1e3:.0f} ms (stuck)"
    if state.phase == Phase.SCAN:
        img_age = inp.t - inp.image_stamp_s
        if not math.isfinite(img_age) or img_age > cfg.image_timeout:
            return Fault.STALE_IMAGE, f"image {img_age:.3f} s old > {cfg.image_timeout:.3f} s"
    if state.phase in (Phase.ALIGN, Phase.SCAN) and math.isfinite(state.low_force_since_s):
        if inp.t - state.low_force_since_s >= cfg.contact_lost_time:
            return Fault.CONTACT_LOST, f"fz < {cfg.contact_lost_force:.2f} N for " \
                f"{inp.t - state.low_force_since_s:.3f} s"
    if state.phase == Phase.APPROACH and inp.t - state.phase_start_s > cfg.approach_timeout:
        return Fault.APPROACH_TIMEOUT, f"no contact after {cfg.approach_timeout:.1f} s"
    return Fault.NONE, ""


def supervisor_step(
    state: SupervisorState, inp: SupervisorInputs, cfg: SupervisorConfig
) -> tuple[SupervisorState, ControlCommand, SupervisorEvent | None]:
    """One tick: (new state, command for the MPC, transition event or None). Pure."""
    t = float(inp.t) if math.isfinite(inp.t) else state.phase_start_s
    w = _as_vector(inp.wrench_T)
    fz = float(w[2]) if w.shape == (6,) and math.isfinite(w[2]) else float("nan")
    # Low-force timer (contact-loss detection) is updated before fault detection.
    low = fz < cfg.contact_lost_force if math.isfinite(fz) else False
    low_since = (state.low_force_since_s if math.isfinite(state.low_force_since_s) else t) \
        if low else float("nan")
    # Stuck-sensor timer: since when the six values have repeated exactly.
    fp = _fingerprint(w) if w.shape == (6,) else float("nan")
    repeat_since = (state.ft_repeat_since_s if math.isfinite(state.ft_repeat_since_s) else t) \
        if fp == state.ft_fingerprint else float("nan")
    state = SupervisorState(state.phase, state.fault, state.phase_start_s, low_since,
                            state.hold_quat, state.stop_requested, fp, repeat_since)

    fault, msg = _detect_fault(state, inp, cfg)
    new_phase = state.phase
    new_fault = state.fault
    if fault != Fault.NONE and state.phase not in (Phase.RETRACT, Phase.DONE, Phase.HOLD):
        new_phase = Phase.RETRACT if fault == Fault.OVER_FORCE else Phase.HOLD
        new_fault = fault
    elif fault == Fault.OVER_FORCE and state.phase in (Phase.HOLD, Phase.DONE):
        new_phase, new_fault = Phase.RETRACT, fault
    elif state.phase == Phase.APPROACH:
        if fz >= cfg.contact_force:
            new_phase, msg = Phase.ALIGN, f"contact at fz = {fz:.2f} N"
        elif state.stop_requested:
            new_phase, msg = Phase.RETRACT, "stop requested"
    elif state.phase == Phase.ALIGN:
        if state.stop_requested:
            new_phase, msg = Phase.RETRACT, "stop requested"
        elif t - state.phase_start_s >= cfg.align_duration:
            new_phase, msg = Phase.SCAN, "aligned"
    elif state.phase == Phase.SCAN:
        if state.stop_requested:
            new_phase, msg = Phase.RETRACT, "stop requested"
        elif cfg.scan_duration is not None and t - state.phase_start_s >= cfg.scan_duration:
            new_phase, msg = Phase.RETRACT, "scan complete"
    elif state.phase == Phase.HOLD:
        if t - state.phase_start_s >= cfg.hold_duration:
            new_phase, msg = Phase.RETRACT, "hold elapsed"
    elif state.phase == Phase.RETRACT:
        clear = math.isfinite(low_since) and t - low_since >= cfg.retract_clear_time
        if clear or t - state.phase_start_s >= cfg.retract_timeout:
            new_phase, msg = Phase.DONE, "clear of the patient" if clear else "retract timeout"

    event = None
    if new_phase != state.phase:
        hold_quat = state.hold_quat
        if new_phase in (Phase.HOLD, Phase.RETRACT, Phase.DONE) and state.phase not in (
            Phase.HOLD, Phase.RETRACT
        ):
            q_meas = np.asarray(inp.q_SP_measured, dtype=float).reshape(-1)
            ok = q_meas.shape == (4,) and _finite(q_meas) and _norm(q_meas) > 1e-9
            hold_quat = _unit_canonical(q_meas) if ok else state.hold_quat
        event = SupervisorEvent(t, state.phase, new_phase, new_fault, msg)
        state = replace(
            state, phase=new_phase, fault=new_fault, phase_start_s=t, hold_quat=hold_quat
        )
    return state, _command(state, inp, cfg), event


def limit_tilt(q_SP: NDArray[np.float64], max_tilt_rad: float) -> NDArray[np.float64]:
    """``q_SP`` (unit, w x y z) with the beam axis z_P tilted at most ``max_tilt_rad`` from z_S.

    Swing-twist about z: ``q = swing ⊗ twist`` with ``twist`` the turn about z_P and ``swing``
    the rotation taking z_S to z_P (about an axis in the x_S-y_S plane); a swing beyond the limit
    is shortened to it, the twist kept. Canonical (w >= 0) on return.
    """
    q = unit_canonical(np.asarray(q_SP, dtype=np.float64))
    tn = math.hypot(q[0], q[3])
    # a half turn about an axis in the x-y plane has no twist: keep none
    twist = np.array([q[0] / tn, 0.0, 0.0, q[3] / tn]) if tn >= 1e-12 else \
        np.array([1.0, 0.0, 0.0, 0.0])
    swing = quat_multiply(q, quat_conjugate(twist))  # z component zero up to rounding
    if 2.0 * math.atan2(math.hypot(*swing[1:]), abs(swing[0])) <= max_tilt_rad:
        return q
    axis = np.sign(swing[0] or 1.0) * np.array([swing[1], swing[2], 0.0])
    return unit_canonical(quat_multiply(quat_from_axis_angle(axis, max_tilt_rad), twist))


def _command(
    state: SupervisorState, inp: SupervisorInputs, cfg: SupervisorConfig
) -> ControlCommand:
    ph = state.phase
    if ph == Phase.SCAN and _finite(inp.policy_quat) and _finite(inp.policy_fz) and (
        _norm(inp.policy_quat) > 1e-9
    ):
        q = unit_canonical(np.asarray(inp.policy_quat, dtype=np.float64).reshape(4))
        if cfg.max_tilt_deg is not None:
            q = limit_tilt(q, math.radians(cfg.max_tilt_deg))
        fz = min(max(float(inp.policy_fz), cfg.contact_force), cfg.force_limit - cfg.force_margin)
        return ControlCommand(ph, state.fault, q, fz, None)
    hold_q = np.array(state.hold_quat)
    if ph == Phase.APPROACH:
        fz = float(_as_vector(inp.wrench_T)[2])
        slow = min(max(1.0 - fz / cfg.approach_force, 0.0), 1.0) if math.isfinite(fz) else 0.0
        return ControlCommand(
            ph, state.fault, hold_q, cfg.approach_force,
            cfg.approach_speed * slow, cfg.approach_speed,
        )  # fmt: skip
    if ph == Phase.ALIGN:
        return ControlCommand(ph, state.fault, hold_q, cfg.align_force, None)
    if ph == Phase.SCAN:
        # An invalid policy target (SCAN's valid one returned above): only on the ALIGN -> SCAN
        # tick (later ticks fault first): keep aligning.
        return ControlCommand(ph, state.fault, hold_q, cfg.align_force, None)
    if ph == Phase.RETRACT:
        return ControlCommand(ph, state.fault, hold_q, 0.0, -cfg.retract_speed)
    return ControlCommand(ph, state.fault, hold_q, 0.0, 0.0)  # HOLD, DONE


class SafetySupervisor:
    """Stateful wrapper of ``supervisor_step`` with an event log (also sent to ``logging``)."""

    def __init__(self, config: SupervisorConfig | None = None, t0: float = 0.0) -> None:
        self.config = config or SupervisorConfig()
        self.state = SupervisorState(phase_start_s=float(t0))
        self.events: list[SupervisorEvent] = []

    def request_stop(self) -> None:
        """Ends the scan: the next tick retracts (from APPROACH, ALIGN or SCAN)."""
        self.state = replace(self.state, stop_requested=True)

    def update(self, inputs: SupervisorInputs) -> ControlCommand:
        self.state, cmd, event = supervisor_step(self.state, inputs, self.config)
        if event is not None:
            self.events.append(event)
            level = logging.WARNING if event.fault != Fault.NONE else logging.INFO
            _log.log(
                level,
                "t=%.3f s %s -> %s (fault %s) %s",
                event.t, event.from_phase.name, event.to_phase.name, event.fault.name,
                event.message,
            )  # fmt: skip
        return cmd
