"""One tick of the scan controller as a pure function of (state vector, inputs): no Drake system.

``ScanControllerCore`` holds what does not change during a run (the MPC workspace built on the
arm model, the configuration and the layout of the state vector); ``tick(x, inputs)`` returns the
next state vector and the supervisor's transition event, if any. The Drake wrapper
(``drake_us.systems.controller.ScanController``) keeps ``x`` in its context and only moves port
values in and out, so a reset, a second context or a restored context reproduce the commands.

Per tick (period ``config.period_s``): the policy's targets are smoothed
(``drake_us.control.targets``, SCAN only, with a feed-forward force lead), the supervisor decides
the phase and the command (``supervisor_step``), and the MPC solves one QP for the joint command
and feed-forward torque (``HybridForceOrientationMpc``). SI units; quaternions (w, x, y, z);
wrench (fx fy fz tx ty tz) applied by the probe to the patient, in T.

State vector slices (``layout``): ``sup`` supervisor (12), ``filter`` target filter (5), ``mpc``
the MPC's state, ``q_cmd`` (n, rad), ``tau`` (n, N·m), ``tq`` (4) and ``tfz`` (1, N) the targets
the MPC tracked, ``pose`` (7) commanded pose in S (target orientation at the commanded face
position), ``diag`` (``DIAGNOSTICS``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from pydrake.math import RigidTransform

from drake_us.control import kernels
from drake_us.control.config import ScanControllerConfig
from drake_us.control.mpc import HybridForceOrientationMpc
from drake_us.control.supervisor import (
    Phase,
    SupervisorEvent,
    SupervisorInputs,
    SupervisorState,
    supervisor_step,
)
from drake_us.control.targets import STATE_SIZE as FILTER_SIZE
from drake_us.control.targets import filter_state
from drake_us.geometry import matrix_to_quat, quat_canonical, quat_normalize

#: Entries of the ``diagnostics`` output.
DIAGNOSTICS = (
    "status",            # 0 ok, 1 solver_failed_hold, 2 solver_failed_retreat, 3 invalid_input
    "solve_time_s",      # wall time of the QP solve
    "solve_cpu_time_s",  # CPU time of the QP solve
    "iterations",        # OSQP iterations
    "fz_measured",       # N
    "fz_target_used",    # N, after clamping to [0, force cap]
    "fz_predicted",      # N, at the end of the first horizon interval
    "force_slack",       # N
    "orientation_error_rad",
    "tangential_error_m",
    "normal_velocity",   # m/s, commanded along the probe axis
    "stiffness",         # N/m, contact estimate
    "damping",           # N·s/m
    "target_clamped",    # 1/0
    "velocity_mode",     # 1: normal velocity tracked (approach, retract, hold); 0: force
)
STATUS_CODES = {"ok": 0, "solver_failed_hold": 1, "solver_failed_retreat": 2,
                "invalid_input_hold": 3}
_IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])


@dataclass(frozen=True)
class TickInputs:
    """What the controller reads at one tick (SI units).

    ``q_SP_measured``: the measured probe orientation in S, or None to compute it from ``q``
    with the controller's arm model. ``wrench_age_s``: the F/T reading's age (0 in simulation).
    """

    t: float
    q: np.ndarray
    v: np.ndarray
    wrench_T: np.ndarray
    q_SP_target: np.ndarray
    fz_target: float
    target_stamp_s: float
    wrench_age_s: float = 0.0
    q_SP_measured: np.ndarray | None = None
    stop: bool = False


class ScanControllerCore:
    """The scan controller's numerics (see the module docstring).

    Args:
      arm_plant: a finalized plant with the arm and the probe holder only (``make_arm_plant``).
      X_WS: the scan frame S in the world of ``arm_plant``.
      q_initial: the arm's start positions (rad): the command before the first tick.
      config: ``ScanControllerConfig`` (validated here).
      probe_frame_name, model_instance_name: P and the arm in ``arm_plant``.
      q_SP_start: the orientation held while approaching and aligning, (w, x, y, z) in S:
        the placement the episode starts from (default identity: the vertical start pose).
    """

    def __init__(self, arm_plant, X_WS: RigidTransform, q_initial,
                 config: ScanControllerConfig | None = None,
                 probe_frame_name: str = "probe_face",
                 model_instance_name: str = "iiwa14", q_SP_start=None) -> None:
        self.config = c = config or ScanControllerConfig()
        c.validate()
        sup = c.supervisor
        instance = arm_plant.GetModelInstanceByName(model_instance_name)
        self.mpc = HybridForceOrientationMpc(
            arm_plant, arm_plant.CreateDefaultContext(), arm_plant.GetFrameByName(probe_frame_name),
            X_WS, instance, c.mpc, period_s=c.period_s, force_limit_N=sup.force_limit,
            force_margin_N=sup.force_margin,
        )
        self.n = n = self.mpc.n
        q0 = np.asarray(q_initial, dtype=np.float64).reshape(-1)
        if q0.shape != (n,) or not np.isfinite(q0).all():
            raise ValueError(f"ScanController: q_initial must be {n} finite values, got {q0}")
        sizes = [("sup", SupervisorState.SIZE), ("filter", FILTER_SIZE),
                 ("mpc", self.mpc.state_size), ("q_cmd", n), ("tau", n), ("tq", 4), ("tfz", 1),
                 ("pose", 7), ("diag", len(DIAGNOSTICS))]
        self.layout: dict[str, slice] = {}
        i = 0
        for name, size in sizes:
            self.layout[name] = slice(i, i + size)
            i += size
        self.size = i
        self._q0 = q0
        self.q_SP_start = _IDENTITY.copy() if q_SP_start is None else quat_canonical(
            quat_normalize(np.asarray(q_SP_start, dtype=np.float64).reshape(4)))
        tf = c.target_filter
        self._filter_gains = (  # targets.target_filter_step's, for one period
            1.0 - math.exp(-c.period_s / tf.orientation_time_constant),
            tf.max_orientation_rate * c.period_s,
            1.0 - math.exp(-c.period_s / tf.force_time_constant), tf.max_force_rate * c.period_s)
        # where the target filter waits outside SCAN: the ALIGN target
        self._filter_align = filter_state(self.q_SP_start, c.supervisor.align_force)

    def initial_state(self) -> np.ndarray:
        """The state vector before the first tick (command = ``q_initial``)."""
        sl = self.layout
        x0 = np.zeros(self.size)
        x0[sl["sup"]] = SupervisorState(hold_quat=tuple(self.q_SP_start)).to_vector()
        x0[sl["filter"]] = self._filter_align
        self.mpc.reset()
        x0[sl["mpc"]] = self.mpc.get_state()
        x0[sl["q_cmd"]] = self._q0
        x0[sl["tq"]] = self.q_SP_start
        x0[sl["pose"]] = np.concatenate([self.q_SP_start,
                                         self.mpc.probe_pose_S(self._q0).translation()])
        return x0

    def phase(self, x: np.ndarray) -> Phase:
        return Phase(int(round(x[self.layout["sup"].start])))

    def tick(self, x: np.ndarray, inp: TickInputs) -> tuple[np.ndarray, SupervisorEvent | None]:
        """The state after one tick from state ``x`` (not modified) with inputs ``inp``."""
        c = self.config
        sup = c.supervisor
        sl = self.layout
        x = np.array(x, dtype=np.float64)
        q = np.asarray(inp.q, dtype=np.float64)
        tq = np.asarray(inp.q_SP_target, dtype=np.float64)
        tfz = float(inp.fz_target)
        if inp.q_SP_measured is not None:
            q_SP = np.asarray(inp.q_SP_measured, dtype=np.float64)
        elif np.isfinite(q).all():
            q_SP = matrix_to_quat(self.mpc.probe_pose_S(q).rotation().matrix())
        else:
            q_SP = np.full(4, np.nan)

        state = SupervisorState.from_vector(x[sl["sup"]])
        if inp.stop and not state.stop_requested:
            state = replace(state, stop_requested=True)
        filt = x[sl["filter"]]
        tq2 = float(tq @ tq) if tq.shape == (4,) else float("nan")
        policy_ok = math.isfinite(tq2) and math.isfinite(tfz) and tq2 > 1e-18
        # targets.target_filter_step's kernel with its constants for this period (a valid
        # target is what that function checks before calling it; an invalid one is not used)
        filt_next = kernels.target_filter_step(filt, tq, tfz, *self._filter_gains) \
            if policy_ok else filt
        lead = c.force_lead_s * (filt_next[4] - filt[4]) / c.period_s
        sup_in = SupervisorInputs(
            t=inp.t, wrench_T=np.asarray(inp.wrench_T, dtype=np.float64),
            wrench_stamp_s=inp.t - inp.wrench_age_s, q_SP_measured=q_SP,
            image_stamp_s=inp.target_stamp_s,
            policy_quat=filt_next[:4] if policy_ok else tq,
            policy_fz=float(filt_next[4] + lead) if policy_ok else tfz,
            extra=np.concatenate([q, np.asarray(inp.v, dtype=np.float64)]),
        )
        state, cmd, event = supervisor_step(state, sup_in, sup)
        if state.phase == Phase.SCAN and policy_ok:
            x[sl["filter"]] = filt_next
        elif state.phase != Phase.SCAN:
            # Outside SCAN the filter waits at the ALIGN target, where SCAN starts from.
            x[sl["filter"]] = self._filter_align

        self.mpc.set_state(x[sl["mpc"]])
        q_cmd, tau, diag = self.mpc.step(
            q, inp.v, inp.wrench_T, cmd.q_SP_target, cmd.fz_target,
            normal_velocity=cmd.normal_velocity, max_normal_speed=cmd.max_normal_speed,
        )
        x[sl["mpc"]] = self.mpc.get_state()
        x[sl["sup"]] = state.to_vector()
        x[sl["q_cmd"]] = q_cmd
        x[sl["tau"]] = tau
        x[sl["tq"]] = cmd.q_SP_target
        x[sl["tfz"]] = cmd.fz_target
        if state.phase == Phase.SCAN and policy_ok and cmd.normal_velocity is None:
            # report the smoothed target, clipped as the supervisor clips
            x[sl["tfz"]] = min(max(float(filt_next[4]), sup.contact_force),
                               sup.force_limit - sup.force_margin)
        pose = sl["pose"].start
        x[pose : pose + 4] = cmd.q_SP_target
        x[pose + 4 : pose + 7] = self.mpc.probe_pose_S(q_cmd).translation()
        x[sl["diag"]] = [
            STATUS_CODES.get(diag.status, 3), diag.solve_time_s, diag.solve_cpu_time_s,
            diag.iterations, diag.fz_measured, diag.fz_target_used,
            float(diag.fz_predicted[0]) if len(diag.fz_predicted) else np.nan,
            diag.force_slack, diag.orientation_error_rad, diag.tangential_error_m,
            diag.normal_velocity, diag.stiffness, diag.damping, float(diag.target_clamped),
            float(diag.mode == "velocity"),
        ]
        return x, event
