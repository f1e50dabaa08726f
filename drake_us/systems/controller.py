"""The scan controller as a Drake LeafSystem: supervisor + target smoothing + hybrid MPC.

``ScanController`` runs ``drake_us.control.scan_tick.ScanControllerCore.tick`` (target smoothing,
``supervisor_step`` for phases and faults, one ``HybridForceOrientationMpc`` QP) at the control
rate (100 Hz by default); this system only owns the ports, the rate and the state in the context.

Ports (SI units; quaternions (w, x, y, z); wrench (fx fy fz tx ty tz) applied by the probe to
the patient, in the F/T frame T, pressing gives fz > 0)::

    position_measured (7, rad) ───────▶ ┌───────────────┐ ──▶ iiwa_position (7, rad)
    velocity_estimated (7, rad/s) ────▶ │               │ ──▶ iiwa_feedforward_torque (7, N·m)
    wrench_T (6) ─────────────────────▶ │ ScanController│ ──▶ phase (1: drake_us.control.Phase)
    q_SP_target (4) ──────────────────▶ │               │ ──▶ fault (1: drake_us.control.Fault)
    fz_target (1, N) ─────────────────▶ │               │ ──▶ target_q_SP (4), target_fz (1, N):
    target_stamp_s (1, s) ────────────▶ │               │       what the MPC tracked this tick
    wrench_age_s (1, s; optional) ────▶ │               │ ──▶ commanded_pose_S (7): target
    probe_pose_S (7; optional) ───────▶ │               │       orientation at the commanded
    stop (1; optional, > 0.5 stops) ──▶ └───────────────┘       face position, in S (for a triad)
                                                           ──▶ diagnostics (DIAGNOSTICS names)

* ``target_stamp_s``: acquisition time of the image behind the policy target (the supervisor
  faults on an image older than ``image_timeout`` in SCAN).
* ``wrench_age_s``: the F/T reading's age from a hardware driver. Unconnected: 0 (the simulated
  F/T sensor is a zero-order hold that is never stale).
* ``probe_pose_S``: the measured probe pose in S; unconnected, it is computed from
  ``position_measured`` with the controller's own arm model and ``X_WS``.

State (discrete): one vector, the supervisor state (12), target-filter state (5), the MPC's state
(``mpc.state_size``: anchor, integrators, last command, warm start, contact estimate) and the
last outputs (layout: ``ScanControllerCore.layout``); and one group per output port, a copy of
that output's slice, which the port reads directly (``DeclareStateOutputPort``). The MPC object
itself is a solver workspace: before each tick it is loaded from the context and stored back
after, so a context reset, a second context or a restored context reproduce the commands exactly.

Transitions are logged with ``logging`` (WARNING for faults) and appended to ``events`` (a log
only, never read back by the controller).
"""

from __future__ import annotations

import logging

import numpy as np
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem

from drake_us.control.config import ScanControllerConfig
from drake_us.control.mpc import HybridForceOrientationMpc
from drake_us.control.scan_tick import DIAGNOSTICS, STATUS_CODES, ScanControllerCore, TickInputs
from drake_us.control.supervisor import Phase, SupervisorEvent

__all__ = ["ScanController", "ScanControllerConfig", "DIAGNOSTICS", "STATUS_CODES"]

_log = logging.getLogger(__name__)


class ScanController(LeafSystem):
    """Supervisor + target filter + hybrid force/orientation MPC (see the module docstring).

    Args:
      arm_plant: a finalized plant with the arm and the probe holder only (``make_arm_plant``).
      X_WS: the scan frame S in the world of ``arm_plant`` (``RigidTransform``).
      q_initial: the arm's start positions (rad): the command before the first tick.
      config: ``ScanControllerConfig`` (the scenario's ``controller:`` section).
      probe_frame_name, model_instance_name: P and the arm in ``arm_plant``.
      q_SP_start: orientation held while approaching and aligning (w, x, y, z; default identity,
        the vertical start pose): the placement an episode starts from.
    """

    def __init__(self, arm_plant, X_WS: RigidTransform, q_initial, config=None,
                 probe_frame_name: str = "probe_face",
                 model_instance_name: str = "iiwa14", q_SP_start=None) -> None:
        super().__init__()
        self.core = core = ScanControllerCore(arm_plant, X_WS, q_initial, config,
                                              probe_frame_name, model_instance_name, q_SP_start)
        self.config = c = core.config
        self.events: list[SupervisorEvent] = []
        self.n = n = core.n
        self._sl = sl = core.layout
        x0 = core.initial_state()
        self._state = self.DeclareDiscreteState(x0)
        self.DeclarePeriodicDiscreteUpdateEvent(c.period_s, c.offset_s, self._update)

        self._q = self.DeclareVectorInputPort("position_measured", n)
        self._v = self.DeclareVectorInputPort("velocity_estimated", n)
        self._w = self.DeclareVectorInputPort("wrench_T", 6)
        self._tq_in = self.DeclareVectorInputPort("q_SP_target", 4)
        self._tfz_in = self.DeclareVectorInputPort("fz_target", 1)
        self._stamp = self.DeclareVectorInputPort("target_stamp_s", 1)
        self._w_age = self.DeclareVectorInputPort("wrench_age_s", 1)
        self._pose = self.DeclareVectorInputPort("probe_pose_S", 7)
        self._stop = self.DeclareVectorInputPort("stop", 1)

        # Each output is its own discrete-state group, a copy of its slice of the state vector
        # written by the update: Drake serves it (DeclareStateOutputPort) without calling
        # back into Python, and it changes only when the update writes it.
        s0 = sl["sup"].start
        self._outputs: list[tuple[object, slice]] = []
        for name, s in (("iiwa_position", sl["q_cmd"]), ("iiwa_feedforward_torque", sl["tau"]),
                        ("phase", slice(s0, s0 + 1)), ("fault", slice(s0 + 1, s0 + 2)),
                        ("target_q_SP", sl["tq"]), ("target_fz", sl["tfz"]),
                        ("commanded_pose_S", sl["pose"]), ("diagnostics", sl["diag"])):
            group = self.DeclareDiscreteState(x0[s])
            self.DeclareStateOutputPort(name, group)
            self._outputs.append((group, s))

    @property
    def mpc(self) -> HybridForceOrientationMpc:
        """The solver workspace (its logical state lives in the context)."""
        return self.core.mpc

    def phase(self, context) -> Phase:
        """The supervisor's phase in ``context`` (this system's context)."""
        return self.core.phase(context.get_discrete_state(self._state).get_value())

    def _update(self, context, discrete_state) -> None:
        inputs = TickInputs(
            t=context.get_time(),
            q=self._q.Eval(context),
            v=self._v.Eval(context),
            wrench_T=self._w.Eval(context),
            q_SP_target=self._tq_in.Eval(context),
            fz_target=float(self._tfz_in.Eval(context)[0]),
            target_stamp_s=float(self._stamp.Eval(context)[0]),
            wrench_age_s=float(self._w_age.Eval(context)[0]) if self._w_age.HasValue(context)
            else 0.0,
            q_SP_measured=np.asarray(self._pose.Eval(context)[:4])
            if self._pose.HasValue(context) else None,
            stop=bool(self._stop.HasValue(context) and self._stop.Eval(context)[0] > 0.5),
        )
        x, event = self.core.tick(context.get_discrete_state(self._state).get_value(), inputs)
        if event is not None:
            self.events.append(event)
            level = logging.WARNING if int(event.fault) != 0 else logging.INFO
            _log.log(level, "t=%.3f s %s -> %s (fault %s) %s", event.t, event.from_phase.name,
                     event.to_phase.name, event.fault.name, event.message)
        discrete_state.get_mutable_vector(self._state).SetFromVector(x)
        for group, s in self._outputs:
            discrete_state.get_mutable_vector(group).SetFromVector(x[s])
