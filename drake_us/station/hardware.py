"""The hardware scan station: the simulated station's ports, served by real drivers.

``MakeScanStation(scenario, hardware=True)`` (or a scenario with a ``hardware:`` section) builds
this diagram instead of the simulation. Same port names and types as ``drake_us.station.station``
(see docs/station.md); where the hardware has no equivalent the value says so (NaN, empty):

Arm (Drake's LCM iiwa interface, on the bus ``scenario.iiwa_driver.lcm_bus``)
  ``iiwa.position`` / ``iiwa.feedforward_torque`` (in) → ``CommandGuard`` → ``IiwaCommandSender``
  → ``LcmPublisherSystem`` (``lcmt_iiwa_command`` on ``hardware.arm.command_channel``, every
  ``command_period_s``). ``LcmSubscriberSystem`` (``lcmt_iiwa_status``; initialization waits up to
  ``wait_for_status_s`` for the first message, then fails naming the channel and URL; it reads
  ``<status_channel>.valid``, where ``LcmValidatingRelay`` republishes only the statuses that
  decode and pass the checks: malformed ones are counted, ``arm_status_counters``) →
  ``IiwaStatusReceiver`` → ``iiwa.position_commanded``, ``iiwa.position_measured``,
  ``iiwa.velocity_estimated``, ``iiwa.state_estimated``, ``iiwa.torque_*``. The status's
  ``utime`` is fed back into the command (as Drake's own LCM clients do).
F/T, video, watchdog (``drake_us.hardware.systems.AddHardwareSensors``)
  ``ft.wrench_T`` (gravity compensated with the sensor pose from the measured joint positions),
  ``ultrasound.image`` (ImageGrey8U 224×224), and the watchdog over the arm status, F/T and
  video ages.
Kinematics (a model of arm, probe holder and scan frame S; not simulated)
  ``probe.pose_S``, ``plant.body_poses`` and ``scene_graph.query`` from the measured joint
  positions; ``plant.state`` is ``iiwa.state_estimated``.
No hardware equivalent
  ``ft.wrench_T_true``, ``ultrasound.contact``, ``imu.angular_velocity``, ``imu.acceleration``:
  NaN; ``ultrasound.labels``: all ``Tissue.NONE``; ``plant.contact_results``: empty.
Hardware only
  ``watchdog.hold`` (1: tripped, latched), ``watchdog.stale`` (per stream, in
  ``watchdog.stream_names`` order), ``watchdog.tripped_by`` (the stale mask that tripped it),
  ``ft.stale``, ``ft.age_s``, ``ft.wrench_T_raw``,
  ``ultrasound.stale``, ``ultrasound.age_s``, ``ultrasound.timestamps``, ``ultrasound.frame_index``,
  ``iiwa.guard`` (1: the guard is holding/retracting).

Safety: the ``CommandGuard`` sits between the exported command inputs and the LCM publisher, so
the station reacts to a tripped watchdog whatever controller is connected: it holds the measured
position, then retracts the probe ``retract_distance_m`` along −z_P (out of the body) over
``retract_duration_s`` and stays there, with zero feed-forward torque, until a new context.

Timing: a ``RealtimePacer`` keeps simulated time at wall-clock time (it sleeps when the
simulator runs ahead), so the station runs correctly under any ``Simulator`` realtime setting.

Subsystem names: ``plant`` (the kinematic model: frame ``S``, arm default positions = the start
pose, as in the simulated station), ``scene_graph``, ``iiwa_status_subscriber``,
``iiwa_status_receiver``, ``iiwa_command_guard``, ``iiwa_command_sender``,
``iiwa_command_publisher``, ``ft_sensor``, ``video_capture``, ``arm_status_age``, ``watchdog``,
``body_poses``, ``probe_pose``, ``sensor_pose``, ``realtime_pacer``.
"""

from __future__ import annotations

import atexit
import time
from pathlib import Path

import numpy as np
from drake import lcmt_iiwa_command, lcmt_iiwa_status
from pydrake.common.value import AbstractValue
from pydrake.geometry import MeshcatVisualizer, MeshcatVisualizerParams, Role, SceneGraph
from pydrake.lcm import DrakeLcm
from pydrake.manipulation import (
    IiwaCommandSender,
    IiwaControlMode,
    IiwaStatusReceiver,
    ParseIiwaControlMode,
)
from pydrake.math import RigidTransform
from pydrake.multibody.plant import ContactResults, MultibodyPlant
from pydrake.multibody.tree import BodyIndex, FixedOffsetFrame
from pydrake.systems.framework import BasicVector, Diagram, DiagramBuilder, LeafSystem
from pydrake.systems.lcm import LcmInterfaceSystem, LcmPublisherSystem, LcmSubscriberSystem
from pydrake.systems.primitives import ConstantValueSource, ConstantVectorSource, Multiplexer
from pydrake.systems.rendering import MultibodyPositionToGeometryPose
from pydrake.systems.sensors import ImageLabel16I

from drake_us.arm import add_arm, dls_ik, make_arm_plant, solve_start_pose
from drake_us.geometry import quat_normalize, to_drake_transform
from drake_us.hardware.lcm_relay import LcmValidatingRelay, check_iiwa_status
from drake_us.hardware.network import NetworkError, check_station_lcm
from drake_us.hardware.systems import AddHardwareSensors
from drake_us.station.patient import default_patient, start_pose_world
from drake_us.station.scenario import Scenario, StationError, validate_scenario
from drake_us.station.visualization import add_commanded_pose_sink, make_meshcat
from drake_us.systems.frame_pose import RelativeFramePose

#: Output ports the hardware station has beyond the simulated station's.
HARDWARE_ONLY_OUTPUTS = (
    "watchdog.hold", "watchdog.stale", "watchdog.tripped_by", "ft.stale", "ft.age_s",
    "ft.wrench_T_raw",
    "ultrasound.stale", "ultrasound.age_s", "ultrasound.timestamps", "ultrasound.frame_index",
    "iiwa.guard",
)
#: Simulated-station outputs the hardware cannot measure (constant NaN / empty on hardware).
UNMEASURED_OUTPUTS = (
    "ft.wrench_T_true", "ultrasound.contact", "imu.angular_velocity", "imu.acceleration",
    "ultrasound.labels", "plant.contact_results",
)


class HardwareStationError(RuntimeError):
    """The hardware station cannot be built; the message says which setting and why."""


# --------------------------------------------------------------------------- numerics


def smoothstep(s: float) -> float:
    """3s² − 2s³ on [0, 1] (clipped): zero slope at both ends."""
    s = min(max(float(s), 0.0), 1.0)
    return s * s * (3.0 - 2.0 * s)


def retract_configuration(
    arm_plant: MultibodyPlant,
    context,
    q: np.ndarray,
    distance_m: float,
    iterations: int = 30,
    damping: float = 1e-4,
) -> np.ndarray:
    """Joint positions (rad) that move the probe face P by ``distance_m`` along its own −z (out
    of the body), orientation unchanged, by damped least squares within the joint limits.

    ``arm_plant``: the arm + probe-holder model (``make_arm_plant``); ``context`` its scratch
    context (overwritten). Returns ``q`` itself for a zero distance.
    """
    q = np.asarray(q, dtype=np.float64).copy()
    if distance_m <= 0:
        return q
    P = arm_plant.GetFrameByName("probe_face")
    arm_plant.SetPositions(context, q)
    X_target = P.CalcPoseInWorld(context).multiply(RigidTransform([0.0, 0.0, -distance_m]))
    return dls_ik(arm_plant, context, q, X_target, iterations=iterations, damping=damping,
                  tolerance=1e-7, clip_to_limits=True)


# --------------------------------------------------------------------------- systems


class CommandGuard(LeafSystem):
    """Passes the arm command through until ``hold``; then holds and retracts (latched).

    Inputs: ``position`` (7, rad) and ``torque`` (7, N·m; with ``with_torque``) from the
    controller, ``position_measured`` (7, rad), ``hold`` (1; > 0.5 trips).
    Outputs: ``position`` (7), ``torque`` (7, zero while guarding), ``guarding`` (1).
    State (discrete, updated every ``period_s``): [guarding, t_trip, q_hold (7), q_retract (7)].

    While ``hold`` is up but the periodic update has not yet latched it (at most one period), the
    output is the measured position. After the trip the command moves from the measured position
    at the trip to ``retract_configuration(..., retract_distance_m)`` along a smoothstep of
    ``retract_duration_s``, then stays.
    """

    def __init__(self, arm_plant: MultibodyPlant, period_s: float, retract_distance_m: float,
                 retract_duration_s: float, with_torque: bool = True) -> None:
        super().__init__()
        self._plant = arm_plant
        self._ctx = arm_plant.CreateDefaultContext()
        self._distance = float(retract_distance_m)
        self._duration = float(retract_duration_s)
        self._q_in = self.DeclareVectorInputPort("position", 7)
        self._tau_in = self.DeclareVectorInputPort("torque", 7) if with_torque else None
        self._q_meas = self.DeclareVectorInputPort("position_measured", 7)
        self._hold = self.DeclareVectorInputPort("hold", 1)
        self._state = self.DeclareDiscreteState(np.concatenate([[0.0, np.nan], np.zeros(14)]))
        self.DeclarePeriodicDiscreteUpdateEvent(period_s, 0.0, self._update)
        self.DeclareVectorOutputPort("position", 7, self._calc_position)
        self.DeclareVectorOutputPort("torque", 7, self._calc_torque)
        self.DeclareVectorOutputPort("guarding", 1, self._calc_guarding,
                                     prerequisites_of_calc={self.xd_ticket()})

    def _x(self, context) -> np.ndarray:
        return context.get_discrete_state(self._state).get_value()

    def _holding(self, context) -> bool:
        return bool(self._hold.HasValue(context) and self._hold.Eval(context)[0] > 0.5)

    def _update(self, context, discrete_state) -> None:
        x = self._x(context)
        if x[0] > 0.5 or not self._holding(context):
            return
        q = np.asarray(self._q_meas.Eval(context), dtype=np.float64)
        q_r = retract_configuration(self._plant, self._ctx, q, self._distance)
        discrete_state.get_mutable_vector(self._state).SetFromVector(
            np.concatenate([[1.0, context.get_time()], q, q_r])
        )

    def _calc_position(self, context, output: BasicVector) -> None:
        x = self._x(context)
        if x[0] > 0.5:
            s = smoothstep((context.get_time() - x[1]) / self._duration)
            output.SetFromVector(x[2:9] + s * (x[9:16] - x[2:9]))
        elif self._holding(context):
            output.SetFromVector(self._q_meas.Eval(context))
        else:
            output.SetFromVector(self._q_in.Eval(context))

    def _calc_torque(self, context, output: BasicVector) -> None:
        if self._tau_in is None or self._x(context)[0] > 0.5 or self._holding(context):
            output.SetFromVector(np.zeros(7))
        else:
            output.SetFromVector(self._tau_in.Eval(context))

    def _calc_guarding(self, context, output: BasicVector) -> None:
        output.SetFromVector([self._x(context)[0]])


class BodyPosesFromPositions(LeafSystem):
    """The model plant's ``body_poses`` (the plant's own output type) from joint positions.

    Input ``position`` (nq, rad); output ``body_poses`` (list of RigidTransform X_WB by body
    index), as ``MultibodyPlant.get_body_poses_output_port`` so ``RelativeFramePose`` can read it.
    """

    def __init__(self, plant: MultibodyPlant) -> None:
        super().__init__()
        self._plant = plant
        self._ctx = plant.CreateDefaultContext()
        self._bodies = [plant.get_body(i) for i in _body_indices(plant)]
        self._q = self.DeclareVectorInputPort("position", plant.num_positions())
        self.DeclareAbstractOutputPort(
            "body_poses", lambda: plant.get_body_poses_output_port().Allocate(), self._calc
        )

    def _calc(self, context, output) -> None:
        self._plant.SetPositions(self._ctx, self._q.Eval(context))
        output.set_value([self._plant.EvalBodyPoseInWorld(self._ctx, b) for b in self._bodies])


def _body_indices(plant: MultibodyPlant):

    return [BodyIndex(i) for i in range(plant.num_bodies())]


class RealtimePacer(LeafSystem):
    """Keeps simulated time from running ahead of wall-clock time (a hardware diagram's clock).

    Every ``period_s`` it sleeps until the wall clock, counted from the first event, reaches the
    simulated time. It never speeds a slow simulation up; ``max_lag_s`` records how far the
    simulation fell behind (s).
    """

    def __init__(self, period_s: float = 0.005) -> None:
        super().__init__()
        self._wall0: float | None = None
        self._t0 = 0.0
        self.max_lag_s = 0.0
        self.DeclarePeriodicPublishEvent(period_s, 0.0, self._pace)
        self.DeclareInitializationPublishEvent(self._start)

    def _start(self, context) -> None:
        self._wall0 = time.monotonic()
        self._t0 = context.get_time()

    def _pace(self, context) -> None:
        if self._wall0 is None:
            self._start(context)
        ahead = (context.get_time() - self._t0) - (time.monotonic() - self._wall0)
        if ahead > 0:
            time.sleep(ahead)
        else:
            self.max_lag_s = max(self.max_lag_s, -ahead)


# --------------------------------------------------------------------------- the station


def _scan_frame(scenario: Scenario, patient) -> RigidTransform:
    hw = scenario.hardware
    if hw.scan_frame_W:

        X = hw.scan_frame_W
        return to_drake_transform(quat_normalize(X[:4]), X[4:])

    return start_pose_world(scenario.volunteer, patient or default_patient(scenario.volunteer))


def add_lcm_buses(builder: DiagramBuilder, lcm_buses) -> dict:
    """A ``DrakeLcm`` per configured bus (None: opted out), each pumped by an
    ``LcmInterfaceSystem`` named ``lcm_<bus>`` in ``builder`` (as Drake's ``ApplyLcmBusConfig``,
    but returning the ``DrakeLcm`` objects, which can also be subscribed to from Python)."""

    out = {}
    for name, params in lcm_buses.items():
        if params is None:
            continue
        lcm = DrakeLcm(params)
        builder.AddNamedSystem(f"lcm_{name}", LcmInterfaceSystem(lcm))
        out[name] = lcm
    return out


def make_hardware_model_plant(X_WS: RigidTransform, q0: np.ndarray,
                              scene_graph: SceneGraph | None = None) -> MultibodyPlant:
    """The hardware station's kinematic model: arm + probe holder, frame ``S`` at ``X_WS`` on the
    world, arm default positions ``q0`` (rad). Gravity is off: placed in a diagram it is never
    driven and stays at ``q0``. Registered with ``scene_graph`` if given (for drawing)."""

    plant = MultibodyPlant(0.0 if scene_graph is not None else 0.1)
    if scene_graph is not None:
        plant.RegisterAsSourceForSceneGraph(scene_graph)
    iiwa, _ = add_arm(plant)
    plant.AddFrame(FixedOffsetFrame("S", plant.world_frame(), X_WS))
    plant.mutable_gravity_field().set_gravity_vector([0.0, 0.0, 0.0])
    plant.Finalize()
    plant.SetDefaultPositions(iiwa, q0)
    return plant


def MakeHardwareStation(
    scenario: Scenario,
    meshcat=None,
    *,
    patient=None,
    base_dir: str | Path | None = None,
) -> Diagram:
    """Builds the hardware scan station for ``scenario`` (which must have a ``hardware:`` section).

    Args:
      scenario: a validated ``Scenario``; ``scenario.hardware`` configures the drivers,
        ``scenario.iiwa_driver`` the arm's control mode and LCM bus, ``scenario.lcm_buses`` the
        buses.
      meshcat: draw the measured arm there; if None and ``scenario.meshcat.enabled`` one is
        created on localhost.
      patient: the anatomy patient, used only to place S when ``hardware.scan_frame_W`` is empty.
      base_dir: a relative ``hardware.ft.calibration_path`` is relative to it (default: the
        current working directory).
    Ports and subsystems: the module docstring.
    """


    validate_scenario(scenario)
    hw = scenario.hardware
    if hw is None:
        raise HardwareStationError(
            "MakeScanStation(hardware=True): the scenario has no 'hardware:' section "
            "(see systems/hardware.yaml)"
        )
    if base_dir is None:
        base_dir = Path.cwd()
    try:  # the LCM buses stay on this host (docs/hardware.md, Network setup)
        check_station_lcm(scenario)
    except NetworkError as e:
        raise HardwareStationError(str(e)) from None
    drv = scenario.iiwa_driver
    try:
        mode = ParseIiwaControlMode(drv.control_mode)
    except Exception as e:  # pydrake raises RuntimeError with its own wording
        raise HardwareStationError(f"iiwa_driver.control_mode: {e}") from None
    if mode == IiwaControlMode.kTorqueOnly:
        raise HardwareStationError("iiwa_driver.control_mode: torque_only is not supported; "
                                   "use position_only or position_and_torque")
    with_torque = mode == IiwaControlMode.kPositionAndTorque

    X_WS = _scan_frame(scenario, patient)
    arm_plant = make_arm_plant()
    # The same start pose as the simulated station (P = S): controllers default to it.
    q0, ok = solve_start_pose(arm_plant, X_WS)
    if not ok:
        raise StationError("hardware: the vertical start pose at the scan frame is not reachable "
                           "within the iiwa's joint limits")

    builder = DiagramBuilder()
    lcm_by_name = add_lcm_buses(builder, scenario.lcm_buses)
    if drv.lcm_bus not in lcm_by_name:
        raise HardwareStationError(f"iiwa_driver.lcm_bus: no bus {drv.lcm_bus!r} in lcm_buses "
                                   f"(have {sorted(lcm_by_name)})")
    lcm = lcm_by_name[drv.lcm_bus]

    plant = make_hardware_model_plant(X_WS, q0)
    builder.AddNamedSystem("plant", plant)

    # --- arm over LCM
    arm = hw.arm
    # Drake's C++ subscriber aborts on an undecodable message: it reads a relayed channel that
    # only carries statuses that decoded and passed the checks (drake_us.hardware.lcm_relay).
    relay = LcmValidatingRelay(lcm, arm.status_channel, lcmt_iiwa_status, check_iiwa_status)
    sub = builder.AddNamedSystem("iiwa_status_subscriber", LcmSubscriberSystem.Make(
        relay.relayed_channel, lcmt_iiwa_status, lcm, use_cpp_serializer=True,
        wait_for_message_on_initialization_timeout=arm.wait_for_status_s,
    ))
    sub.set_name("iiwa_status_subscriber")
    rx = builder.AddNamedSystem("iiwa_status_receiver", IiwaStatusReceiver(7))
    builder.Connect(sub.get_output_port(), rx.get_input_port())
    guard = builder.AddNamedSystem("iiwa_command_guard", CommandGuard(
        make_arm_plant(), arm.command_period_s, arm.retract_distance_m, arm.retract_duration_s,
        with_torque,
    ))
    tx = builder.AddNamedSystem("iiwa_command_sender", IiwaCommandSender(7, mode))
    pub = builder.AddNamedSystem("iiwa_command_publisher", LcmPublisherSystem.Make(
        arm.command_channel, lcmt_iiwa_command, lcm, publish_period=arm.command_period_s,
        use_cpp_serializer=True,
    ))
    builder.Connect(tx.get_output_port(), pub.get_input_port())
    builder.Connect(rx.GetOutputPort("time_measured"), tx.GetInputPort("time"))
    builder.Connect(rx.GetOutputPort("position_measured"), guard.GetInputPort("position_measured"))
    builder.Connect(guard.GetOutputPort("position"), tx.GetInputPort("position"))
    builder.ExportInput(guard.GetInputPort("position"), "iiwa.position")
    if with_torque:
        builder.ExportInput(guard.GetInputPort("torque"), "iiwa.feedforward_torque")
        builder.Connect(guard.GetOutputPort("torque"), tx.GetInputPort("torque"))
    for name in ("position_commanded", "position_measured", "velocity_estimated",
                 "torque_commanded", "torque_measured", "torque_external"):
        builder.ExportOutput(rx.GetOutputPort(name), f"iiwa.{name}")
    state = builder.AddNamedSystem("iiwa_state", Multiplexer([7, 7]))
    builder.Connect(rx.GetOutputPort("position_measured"), state.get_input_port(0))
    builder.Connect(rx.GetOutputPort("velocity_estimated"), state.get_input_port(1))
    builder.ExportOutput(state.get_output_port(), "iiwa.state_estimated")
    builder.ExportOutput(state.get_output_port(), "plant.state")
    builder.ExportOutput(guard.GetOutputPort("guarding"), "iiwa.guard")

    # --- kinematics from the measured positions
    poses = builder.AddNamedSystem("body_poses", BodyPosesFromPositions(plant))
    builder.Connect(rx.GetOutputPort("position_measured"), poses.GetInputPort("position"))
    builder.ExportOutput(poses.GetOutputPort("body_poses"), "plant.body_poses")
    probe_pose = builder.AddNamedSystem("probe_pose", RelativeFramePose(
        plant, plant.GetFrameByName("S"), plant.GetFrameByName("probe_face")))
    builder.Connect(poses.GetOutputPort("body_poses"), probe_pose.GetInputPort("body_poses"))
    builder.ExportOutput(probe_pose.GetOutputPort("pose"), "probe.pose_S")
    sensor_pose = builder.AddNamedSystem("sensor_pose", RelativeFramePose(
        plant, plant.world_frame(), plant.GetJointByName("ft_sensor_weld").frame_on_child()))
    builder.Connect(poses.GetOutputPort("body_poses"), sensor_pose.GetInputPort("body_poses"))

    # --- F/T, video, watchdog
    try:
        sensors = AddHardwareSensors(builder, hw, lcm_by_name,
                                     arm_status=(lcm, relay.relayed_channel),
                                     base_dir=base_dir, wait_on_init_s=arm.wait_for_status_s,
                                     ft_timeout_s=scenario.controller.supervisor.ft_timeout,
                                     video_timeout_s=scenario.controller.supervisor.image_timeout)
    except Exception as e:
        raise HardwareStationError(f"hardware: {' '.join(str(e).split())}") from None
    ft, video, wd = sensors.ft, sensors.video, sensors.watchdog
    builder.Connect(sensor_pose.GetOutputPort("pose"), ft.GetInputPort("pose_WT"))
    builder.Connect(wd.GetOutputPort("hold"), guard.GetInputPort("hold"))
    builder.ExportOutput(ft.GetOutputPort("wrench_T"), "ft.wrench_T")
    builder.ExportOutput(ft.GetOutputPort("wrench_T_raw"), "ft.wrench_T_raw")
    builder.ExportOutput(ft.GetOutputPort("stale"), "ft.stale")
    builder.ExportOutput(ft.GetOutputPort("age_s"), "ft.age_s")
    builder.ExportOutput(video.GetOutputPort("image"), "ultrasound.image")
    builder.ExportOutput(video.GetOutputPort("stale"), "ultrasound.stale")
    builder.ExportOutput(video.GetOutputPort("age_s"), "ultrasound.age_s")
    builder.ExportOutput(video.GetOutputPort("timestamps"), "ultrasound.timestamps")
    builder.ExportOutput(video.GetOutputPort("frame_index"), "ultrasound.frame_index")
    builder.ExportOutput(wd.GetOutputPort("hold"), "watchdog.hold")
    builder.ExportOutput(wd.GetOutputPort("stale"), "watchdog.stale")
    builder.ExportOutput(wd.GetOutputPort("tripped_by"), "watchdog.tripped_by")

    # --- what the hardware cannot measure
    for name, size in (("ft.wrench_T_true", 6), ("ultrasound.contact", 3),
                       ("imu.angular_velocity", 3), ("imu.acceleration", 3)):
        src = builder.AddNamedSystem(f"unmeasured_{name}", ConstantVectorSource(np.full(size,
                                                                                        np.nan)))
        builder.ExportOutput(src.get_output_port(), name)
    labels = builder.AddNamedSystem("unmeasured_ultrasound.labels", ConstantValueSource(
        AbstractValue.Make(ImageLabel16I(224, 224, 0))))
    builder.ExportOutput(labels.get_output_port(), "ultrasound.labels")
    contacts = builder.AddNamedSystem("unmeasured_plant.contact_results",
                                      ConstantValueSource(AbstractValue.Make(ContactResults())))
    builder.ExportOutput(contacts.get_output_port(), "plant.contact_results")

    # --- geometry of the measured arm (scene_graph.query, Meshcat)
    scene_graph = builder.AddNamedSystem("scene_graph", SceneGraph())
    vis_plant = make_hardware_model_plant(X_WS, q0, scene_graph)
    to_pose = builder.AddNamedSystem("geometry_pose",
                                     MultibodyPositionToGeometryPose(vis_plant))
    builder.Connect(rx.GetOutputPort("position_measured"), to_pose.get_input_port())
    builder.Connect(to_pose.get_output_port(),
                    scene_graph.get_source_pose_port(vis_plant.get_source_id()))
    builder.ExportOutput(scene_graph.get_query_output_port(), "scene_graph.query")
    if meshcat is None and scenario.meshcat.enabled:

        meshcat = make_meshcat(scenario.meshcat)
    if meshcat is not None:

        MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat, MeshcatVisualizerParams(
            role=Role.kIllustration, publish_period=scenario.meshcat.publish_period_s))
    add_commanded_pose_sink(builder)

    builder.AddNamedSystem("realtime_pacer", RealtimePacer(arm.command_period_s))
    diagram = builder.Build()
    diagram.set_name("scan_station_hardware")
    diagram.arm_status_relay = relay  # counters: accepted, rejected (by reason)
    # Driver threads (video reader) and sockets end before interpreter shutdown, not during it.
    atexit.register(close_hardware_drivers, [video.source, ft.source])
    return diagram


def arm_status_counters(station: Diagram) -> dict:
    """{"accepted": n, "rejected": {reason: n}} of the hardware station's arm-status validation
    (its ``arm_status_relay``)."""
    relay = station.arm_status_relay
    return {"accepted": relay.accepted, "rejected": dict(relay.rejected)}


def close_hardware_drivers(sources) -> None:
    """Closes the drivers (video capture thread, F/T socket); safe to call twice."""
    for src in sources:
        close = getattr(src, "close", None)
        if close is not None:
            try:
                close()
            except Exception:  # noqa: BLE001 - best effort at shutdown
                pass
