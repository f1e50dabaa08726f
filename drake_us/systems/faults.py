"""Fault injection in the closed loop: Drake glue around ``drake_us.control.faults``.

``FaultInjector`` sits between the station and the skill/controller systems and corrupts what
they exchange (F/T, image, arm status, arm command, policy targets) while a fault is active;
``AddFaultInjection(builder, station, systems, faults)`` splices it into a diagram that
``AddSkillScanController`` already wired, by re-routing those connections::

    station ft.wrench_T ───────────▶ ┌───────────────┐ ──▶ controller wrench_T
                                     │               │ ──▶ controller wrench_age_s (ft.age_s)
    station iiwa.position_measured ▶ │               │ ──▶ controller position_measured
    station iiwa.velocity_estimated▶ │               │ ──▶ controller velocity_estimated
    station probe.pose_S ──────────▶ │ FaultInjector │ ──▶ controller probe_pose_S
    station ultrasound.image ──────▶ │               │ ──▶ encoder image, image_age_s
    policy q_SP_target, wrench_target▶│              │ ──▶ controller q_SP_target, fz_target
    controller iiwa_position, ─────▶ │               │ ──▶ station iiwa.position,
      iiwa_feedforward_torque        └───────────────┘       iiwa.feedforward_torque

The ages play the hardware drivers' role (``ft.age_s``, ``ultrasound.age_s`` of
``drake_us.station.hardware``): 0 while fresh, growing during ft_silence / image_stall.

``PatientMotionSource`` is the breathing joint's desired state with the patient faults
(``patient_displacement``), used by the simulated station; ``PatientContactForce`` is the
ground truth the campaign scores: the contact force on the patient's torso from the plant's
contact results (never the F/T reading).

State: what a holding fault holds (the reading, frame, status or command at its start) is
captured by a one-shot event at the fault's start into the context's abstract state.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem
from pydrake.systems.sensors import ImageGrey8U

from drake_us.control.faults import (
    FOREVER_S,
    FaultConfig,
    corrupt_image,
    corrupt_policy,
    corrupt_wrench,
    hold_arm_status,
    hold_command,
    patient_displacement,
)

IMAGE_SIZE = 224
#: Kinds that hold a value captured at their start, and what they capture.
_CAPTURES = {
    "ft_silence": "wrench", "ft_stuck": "wrench",
    "image_freeze": "image", "image_stall": "image",
    "arm_status_stale": "arm", "arm_command_lost": "command",
}
#: Faults the injector applies (the others act on the patient: ``drake_us.station``).
INJECTED_GROUPS = ("ft", "image", "arm", "policy")


class FaultInjector(LeafSystem):
    """Applies the ``ft``, ``image``, ``arm`` and ``policy`` faults of ``faults`` to the signals
    that pass through it (module docstring); other kinds are ignored here.

    Args:
      faults: the scenario's ``faults:`` list (``drake_us.control.faults.FaultConfig``).
      n: number of arm joints.
      seed: seed of the noise image (with the fault index and the time, ``noise_image``).

    Every input has an output of the same name; outputs depend only on their own input, the
    time and the captured values, so the injector adds no algebraic loop.
    """

    def __init__(self, faults: Sequence[FaultConfig], n: int = 7, seed: int = 0) -> None:
        super().__init__()
        self.faults = [f for f in faults if f.group in INJECTED_GROUPS]
        for f in self.faults:
            f.validate()
        self.n = int(n)
        self.seed = int(seed)
        self._in = {}
        for name, size in (("wrench_T", 6), ("position_measured", n), ("velocity_estimated", n),
                           ("probe_pose_S", 7), ("q_SP_target", 4), ("wrench_target", 6),
                           ("iiwa_position", n), ("iiwa_feedforward_torque", n)):
            self._in[name] = self.DeclareVectorInputPort(name, size)
        self._in["image"] = self.DeclareAbstractInputPort(
            "image", AbstractValue.Make(ImageGrey8U(IMAGE_SIZE, IMAGE_SIZE)))
        # One abstract state per holding fault: None until its start, then the captured value.
        self._held: dict[int, int] = {}
        for i, f in enumerate(self.faults):
            what = _CAPTURES.get(f.kind)
            if what is None:
                continue
            self._held[i] = self.DeclareAbstractState(AbstractValue.Make(None))
            self.DeclarePeriodicUnrestrictedUpdateEvent(
                FOREVER_S, float(f.start_s),
                lambda ctx, state, i=i, what=what: self._capture(ctx, state, i, what))
        t = {self.time_ticket(), self.all_state_ticket()}

        def dep(*names):
            return t | {self._in[k].ticket() for k in names}

        self.DeclareVectorOutputPort("wrench_T", 6, self._calc_wrench,
                                     prerequisites_of_calc=dep("wrench_T"))
        self.DeclareVectorOutputPort("ft_age_s", 1, self._calc_wrench_age,
                                     prerequisites_of_calc=dep("wrench_T"))
        for k, (name, size) in enumerate((("position_measured", n), ("velocity_estimated", n),
                                          ("probe_pose_S", 7))):
            self.DeclareVectorOutputPort(
                name, size, lambda ctx, out, k=k: self._calc_arm(ctx, out, k),
                prerequisites_of_calc=dep("position_measured", "velocity_estimated",
                                          "probe_pose_S"))
        self.DeclareAbstractOutputPort(
            "image", lambda: AbstractValue.Make(ImageGrey8U(IMAGE_SIZE, IMAGE_SIZE)),
            self._calc_image, prerequisites_of_calc=dep("image"))
        self.DeclareVectorOutputPort("image_age_s", 1, self._calc_image_age,
                                     prerequisites_of_calc=dep("image"))
        self.DeclareVectorOutputPort("q_SP_target", 4,
                                     lambda ctx, out: self._calc_policy(ctx, out, 0),
                                     prerequisites_of_calc=dep("q_SP_target", "wrench_target"))
        self.DeclareVectorOutputPort("wrench_target", 6,
                                     lambda ctx, out: self._calc_policy(ctx, out, 1),
                                     prerequisites_of_calc=dep("q_SP_target", "wrench_target"))
        for k, name in enumerate(("iiwa_position", "iiwa_feedforward_torque")):
            self.DeclareVectorOutputPort(
                name, n, lambda ctx, out, k=k: self._calc_command(ctx, out, k),
                prerequisites_of_calc=dep("iiwa_position", "iiwa_feedforward_torque"))

    # ------------------------------------------------------------------ helpers

    def _vec(self, context, name: str) -> np.ndarray:
        port = self._in[name]
        if not port.HasValue(context):
            raise RuntimeError(f"FaultInjector: input {name!r} is not connected")
        return np.asarray(port.Eval(context), dtype=np.float64)

    def _arm_stack(self, context) -> np.ndarray:
        return np.concatenate([self._vec(context, "position_measured"),
                               self._vec(context, "velocity_estimated"),
                               self._vec(context, "probe_pose_S")])

    def _command_stack(self, context) -> np.ndarray:
        return np.concatenate([self._vec(context, "iiwa_position"),
                               self._vec(context, "iiwa_feedforward_torque")])

    def _image(self, context) -> np.ndarray:
        return np.asarray(self._in["image"].Eval(context).data)[:, :, 0]

    def _captured(self, context, what: str) -> dict[int, np.ndarray]:
        out = {}
        for i, idx in self._held.items():
            if _CAPTURES[self.faults[i].kind] != what:
                continue
            v = context.get_abstract_state(idx).get_value()
            if v is not None:
                out[i] = v
        return out

    def _capture(self, context, state, i: int, what: str) -> None:
        if context.get_abstract_state(self._held[i]).get_value() is not None:
            return  # one capture per fault (the event is periodic with a huge period)
        if what == "wrench":
            value = self._vec(context, "wrench_T").copy()
        elif what == "image":
            value = self._image(context).copy()
        elif what == "arm":
            value = self._arm_stack(context)
        else:
            value = self._command_stack(context)
        state.get_mutable_abstract_state(self._held[i]).set_value(value)

    # ------------------------------------------------------------------ outputs

    def _wrench(self, context):
        return corrupt_wrench(self.faults, context.get_time(), self._vec(context, "wrench_T"),
                              self._captured(context, "wrench"))

    def _calc_wrench(self, context, output: BasicVector) -> None:
        output.SetFromVector(self._wrench(context)[0])

    def _calc_wrench_age(self, context, output: BasicVector) -> None:
        output.SetFromVector([self._wrench(context)[1]])

    def _calc_arm(self, context, output: BasicVector, k: int) -> None:
        x = hold_arm_status(self.faults, context.get_time(), self._arm_stack(context),
                            self._captured(context, "arm"))
        n = self.n
        output.SetFromVector((x[:n], x[n:2 * n], x[2 * n:])[k])

    def _image_out(self, context):
        return corrupt_image(self.faults, context.get_time(), self._image(context),
                             self._captured(context, "image"), self.seed)

    def _calc_image(self, context, output) -> None:
        img, _, changed = self._image_out(context)
        if not changed:
            output.set_value(self._in["image"].Eval(context))
            return
        frame = ImageGrey8U(IMAGE_SIZE, IMAGE_SIZE)
        frame.mutable_data[:, :, 0] = img
        output.set_value(frame)

    def _calc_image_age(self, context, output: BasicVector) -> None:
        output.SetFromVector([self._image_out(context)[1]])

    def _calc_policy(self, context, output: BasicVector, k: int) -> None:
        q, w = corrupt_policy(self.faults, context.get_time(), self._vec(context, "q_SP_target"),
                              self._vec(context, "wrench_target"))
        output.SetFromVector(q if k == 0 else w)

    def _calc_command(self, context, output: BasicVector, k: int) -> None:
        x = hold_command(self.faults, context.get_time(), self._command_stack(context),
                         self._captured(context, "command"))
        output.SetFromVector(x[:self.n] if k == 0 else x[self.n:])


class PatientMotionSource(LeafSystem):
    """The breathing joint's desired state ``[q (m), v (m/s)]``, q outward (towards the probe):
    breathing with the patient faults of ``faults`` (``patient_displacement``). No state."""

    def __init__(self, amplitude_m: float, period_s: float,
                 faults: Sequence[FaultConfig] = ()) -> None:
        super().__init__()
        self.amplitude_m = float(amplitude_m)
        self.period_s = float(period_s)
        self.faults = [f for f in faults if f.group == "patient"]
        self.DeclareVectorOutputPort("desired_state", 2, self._calc,
                                     prerequisites_of_calc={self.time_ticket()})

    def _calc(self, context, output: BasicVector) -> None:
        output.SetFromVector(patient_displacement(context.get_time(), self.amplitude_m,
                                                  self.period_s, self.faults))


class PatientContactForce(LeafSystem):
    """Ground-truth contact force on the patient: ``force`` (2) = [normal force along S +z (N,
    pressing > 0), magnitude of the total force (N)], summed over every hydroelastic and point
    contact that involves one of ``torso_geometries``; from ``contact_results``.

    Args:
      plant: the station's plant (for the contact-results port type).
      torso_geometries: the torso's collision geometry ids.
      R_WS: the scan frame's orientation in the world (3×3; constant: breathing translates S).
    """

    def __init__(self, plant, torso_geometries, R_WS: np.ndarray) -> None:
        super().__init__()
        self._ids = set(torso_geometries)
        self._z_S = np.asarray(R_WS, dtype=np.float64)[:, 2].copy()
        self._plant = plant
        self._contacts = self.DeclareAbstractInputPort(
            "contact_results", plant.get_contact_results_output_port().Allocate())
        self.DeclareVectorOutputPort("force", 2, self._calc)

    def force_on_patient_W(self, contact_results) -> np.ndarray:
        """The total contact force (3, N, world frame) applied to the torso."""
        f = np.zeros(3)
        for i in range(contact_results.num_hydroelastic_contacts()):
            info = contact_results.hydroelastic_contact_info(i)
            s = info.contact_surface()
            f_on_M = np.asarray(info.F_Ac_W().translational())
            if s.id_N() in self._ids:
                f -= f_on_M  # F_Ac_W acts on M; N (the torso) gets the opposite
            elif s.id_M() in self._ids:
                f += f_on_M
        for i in range(contact_results.num_point_pair_contacts()):
            info = contact_results.point_pair_contact_info(i)
            pp = info.point_pair()
            f_on_B = np.asarray(info.contact_force())
            if pp.id_B in self._ids:
                f += f_on_B
            elif pp.id_A in self._ids:
                f -= f_on_B
        return f

    def _calc(self, context, output: BasicVector) -> None:
        f = self.force_on_patient_W(self._contacts.Eval(context))
        output.SetFromVector([float(f @ self._z_S), float(np.linalg.norm(f))])


def _source_of(builder, port):
    """The output port connected to input ``port`` in ``builder`` (None if unconnected)."""
    system, index = port.get_system(), port.get_index()
    for (dst, dst_index), (src, src_index) in builder.connection_map().items():
        if dst is system and int(dst_index) == int(index):
            return src.get_output_port(src_index)
    return None


def AddFaultInjection(builder, station, systems, faults: Sequence[FaultConfig], *,
                      seed: int = 0, name: str = "fault_injector") -> FaultInjector:
    """Splices a ``FaultInjector`` into a closed loop that ``AddSkillScanController`` wired
    onto the simulated ``station`` (``systems``: its ``SkillScanSystems``); returns it.

    Every connection station → (controller, encoder, measured-w builder), policy → controller
    and controller → station that the injector corrupts is re-routed through it, and its ages
    feed the controller's ``wrench_age_s`` and the encoder's ``image_age_s``. Loggers and
    other readers of the station keep the station's own (uncorrupted) signals.
    """
    ctl, enc = systems.controller, systems.encoder
    for port in (ctl.GetInputPort("wrench_age_s"), enc.GetInputPort("image_age_s")):
        if _source_of(builder, port) is not None:
            raise ValueError("AddFaultInjection: the station already reports reading ages (a "
                             "hardware station); faults are injected into the simulation only")
    inj = builder.AddSystem(FaultInjector(faults, ctl.n, seed))
    inj.set_name(name)
    # (consumer input, injector port name): the injector's input takes the consumer's source.
    routes = [(ctl.GetInputPort("wrench_T"), "wrench_T"),
              (ctl.GetInputPort("position_measured"), "position_measured"),
              (ctl.GetInputPort("velocity_estimated"), "velocity_estimated"),
              (ctl.GetInputPort("probe_pose_S"), "probe_pose_S"),
              (enc.GetInputPort("image"), "image"),
              (ctl.GetInputPort("q_SP_target"), "q_SP_target"),
              (systems.fz_target.get_input_port(0), "wrench_target"),
              (station.GetInputPort("iiwa.position"), "iiwa_position")]
    if station.HasInputPort("iiwa.feedforward_torque"):
        routes.append((station.GetInputPort("iiwa.feedforward_torque"),
                       "iiwa_feedforward_torque"))
    if systems.measured_w is not None:
        routes += [(systems.measured_w.GetInputPort("wrench_T"), "wrench_T"),
                   (systems.measured_w.GetInputPort("probe_pose_S"), "probe_pose_S")]
    fed: set[str] = set()
    for dest, port_name in routes:
        src = _source_of(builder, dest)
        if src is None:
            raise ValueError(f"AddFaultInjection: {dest.get_system().get_name()}."
                             f"{dest.get_name()} is not connected; wire the loop first "
                             "(AddSkillScanController)")
        builder.Disconnect(src, dest)
        if port_name not in fed:
            builder.Connect(src, inj.GetInputPort(port_name))
            fed.add(port_name)
        builder.Connect(inj.GetOutputPort(port_name), dest)
    if "iiwa_feedforward_torque" not in fed:  # a position_only driver: nothing to hold
        builder.Connect(ctl.GetOutputPort("iiwa_feedforward_torque"),
                        inj.GetInputPort("iiwa_feedforward_torque"))
    builder.Connect(inj.GetOutputPort("ft_age_s"), ctl.GetInputPort("wrench_age_s"))
    builder.Connect(inj.GetOutputPort("image_age_s"), enc.GetInputPort("image_age_s"))
    return inj
