"""MakeScanStation: the simulated ultrasound scan station as one Drake diagram.

In the style of Drake's hardware-station pattern (``examples/hardware_sim``): a scenario in, a
diagram with named ports out; the simulated arm is driven by Drake's ``SimIiwaDriver`` law (built
from Drake's discrete primitives, ``drake_us.station.sim_driver``) so the hardware station can swap
in behind the same port names.

Diagram ports (units and frames; see docs/station.md):

Inputs
  ``iiwa.position``            (7) commanded joint positions, rad.
  ``iiwa.feedforward_torque``  (7) feed-forward joint torques, N·m. Present in the driver's
                               ``position_and_torque`` mode (the default), where it must be
                               connected (zeros for none); absent in ``position_only``.
  ``probe.commanded_pose_S``   (7) commanded probe pose in S, (w, x, y, z, px, py, pz); only drawn
                               (Meshcat triad); optional.
Outputs
  ``iiwa.position_commanded``, ``iiwa.position_measured`` (7, rad), ``iiwa.velocity_estimated``
  (7, rad/s), ``iiwa.state_estimated`` (14), ``iiwa.torque_commanded``, ``iiwa.torque_measured``,
  ``iiwa.torque_external`` (7, N·m): the driver's outputs.
  ``ft.wrench_T``       (6) sampled F/T reading, N and N·m, in T about T, gravity compensated,
                        ATI Gamma noise/resolution/bias drift; the wrench the probe applies to the
                        patient (pressing: fz > 0).
  ``ft.wrench_T_true``  (6) the same without sensor model (scoring only; no hardware equivalent).
  ``probe.pose_S``      (7) probe-face frame P in the scan frame S: quaternion (w, x, y, z), w >= 0,
                        then position (m).
  ``ultrasound.image``  ImageGrey8U 224×224 (abstract), ``ultrasound.labels`` ImageLabel16I,
  ``ultrasound.contact`` (3) [normal force N, plant indentation m, image-law indentation m].
  ``imu.angular_velocity`` (3, rad/s) and ``imu.acceleration`` (3, m/s², specific force: reads
                        +g up at rest), both in the IMU frame; ideal (noise-free) Drake sensors.
  ``plant.state``, ``plant.contact_results``, ``plant.body_poses``, ``scene_graph.query``.

Faults: the scenario's patient-motion faults (``patient_jolt``, ``patient_away``,
``breathing_amplitude``; ``drake_us.control.faults``) are part of the breathing joint's desired
trajectory (``drake_us.systems.faults.PatientMotionSource``); signal faults are injected between
the station and the controller (``AddFaultInjection``), tissue stiffening in the context
(``drake_us.station.faults``); docs/reliability.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydrake.common import RandomDistribution, RandomGenerator
from pydrake.geometry import (
    AddCompliantHydroelasticProperties,
    AddContactMaterial,
    CollisionFilterDeclaration,
    Cylinder,
    GeometrySet,
    ProximityProperties,
)
from pydrake.manipulation import SimIiwaDriver
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.plant import (
    AddMultibodyPlant,
    CoulombFriction,
    MultibodyPlant,
)
from pydrake.multibody.tree import (
    FixedOffsetFrame,
    JointActuatorIndex,
    PdControllerGains,
    PrismaticJoint,
    SpatialInertia,
)
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import (
    Adder,
    ConstantVectorSource,
    Multiplexer,
    RandomSource,
    Sine,
)
from pydrake.systems.sensors import Accelerometer, Gyroscope

from drake_us.arm import (
    BED_URL,
    add_arm,
    default_arm_positions,
    make_arm_plant,
    make_parser,
    solve_start_pose,
)
from drake_us.station.hardware import MakeHardwareStation
from drake_us.station.patient import (
    BED_TOP_Z,
    ContactLaw,
    default_patient,
    default_renderer,
    matched_torso,
    placement_start_pose_S,
    scan_frame_in_world,
    start_pose_world,
)
from drake_us.station.scenario import Scenario, StationError, validate_scenario
from drake_us.station.sim_driver import AddDiscreteSimIiwaDriver, plant_pd_gains
from drake_us.station.visualization import (
    add_commanded_pose_sink,
    add_station_visualization,
    make_meshcat,
)
from drake_us.systems.faults import PatientMotionSource
from drake_us.systems.frame_pose import RelativeFramePose
from drake_us.systems.ft_sensor import FtSensor
from drake_us.systems.ultrasound_probe import UltrasoundProbe

__all__ = [
    "MakeScanStation", "StationError", "FACE_SIZE_M", "FACE_AREA_M2", "add_patient",
    "add_breathing_source", "station_start_positions", "seed_station_context",
    # the arm model and the start pose, re-exported for station users
    "add_arm", "make_arm_plant", "make_parser", "solve_start_pose", "start_pose_world",
]

#: Probe-face contact footprint (m): array x elevation, as in models/urdf/probe_face.obj.
FACE_SIZE_M = (0.065, 0.02)
FACE_AREA_M2 = FACE_SIZE_M[0] * FACE_SIZE_M[1]


# --------------------------------------------------------------------------- patient


@dataclass(frozen=True)
class PatientHandles:
    instance: object
    torso: object
    frame_S: object
    torso_geometry: object
    breathing_joint: object | None
    hydroelastic_modulus_pa: float
    torso_radius_m: float


def add_patient(
    plant: MultibodyPlant, scenario: Scenario, law: ContactLaw, X_WS0: RigidTransform
) -> PatientHandles:
    """Adds the patient's torso: a body whose frame is S, carrying the compliant torso cylinder.

    The cylinder has the anatomy's skin radius R, its axis along S x through (0, 0, R), and the
    modulus that matches ``law`` (see ``matched_torso``). With breathing (or a patient-motion
    fault in ``scenario.faults``) the torso slides along −z_S (outward) on a PD-driven
    prismatic joint; without, it is welded.
    """
    cfg = scenario.patient
    torso_spec = matched_torso(law, law.torso_radius_m, FACE_AREA_M2, cfg.torso_length_m)
    R = torso_spec.radius_m
    instance = plant.AddModelInstance("patient")
    mass = cfg.breathing.torso_mass_kg
    inertia = SpatialInertia.SolidBoxWithMass(mass, 0.3, 0.24, 0.2)
    torso = plant.AddRigidBody("patient_torso", instance, inertia)
    frame_S = plant.AddFrame(FixedOffsetFrame("S", torso.body_frame(), RigidTransform()))
    b = cfg.breathing
    joint = None
    moves = any(f.group == "patient" for f in scenario.faults)
    if b.enabled and (b.amplitude_m > 0 or moves):
        site = plant.AddFrame(FixedOffsetFrame("patient_site", plant.world_frame(), X_WS0))
        joint = plant.AddJoint(
            PrismaticJoint("patient_breathing", site, torso.body_frame(), [0.0, 0.0, -1.0])
        )
        actuator = plant.AddJointActuator("patient_breathing_actuator", joint)
        actuator.set_controller_gains(
            PdControllerGains(p=b.stiffness_n_per_m, d=b.damping_n_s_per_m)
        )
    else:
        plant.WeldFrames(plant.world_frame(), torso.body_frame(), X_WS0)

    props = ProximityProperties()
    AddCompliantHydroelasticProperties(
        cfg.resolution_hint_m, torso_spec.hydroelastic_modulus_pa, props
    )
    AddContactMaterial(
        dissipation=cfg.hunt_crossley_dissipation_s_per_m,
        friction=CoulombFriction(cfg.friction, cfg.friction),
        properties=props,
    )
    shape = Cylinder(R, torso_spec.length_m)
    X_S_axis = RigidTransform(RotationMatrix.MakeYRotation(np.pi / 2), [0.0, 0.0, R])
    torso_id = plant.RegisterCollisionGeometry(torso, X_S_axis, shape, "torso_skin", props)
    plant.RegisterVisualGeometry(
        torso, X_S_axis, shape, "torso_skin_visual", np.array([0.93, 0.76, 0.65, 0.85])
    )
    return PatientHandles(instance, torso, frame_S, torso_id, joint,
                          torso_spec.hydroelastic_modulus_pa, R)


def ft_average_samples(ft_cfg, time_step: float) -> int:
    """How many true wrenches the F/T sensor averages per sample (``FtSensor.average_samples``):
    one per plant step within its sample period (at least 1; 1 with ``average`` off or on a
    continuous plant)."""
    if not ft_cfg.average or time_step <= 0:
        return 1
    return max(1, math.ceil(1.0 / (float(ft_cfg.rate_hz) * float(time_step)) - 1e-9))


def add_breathing_source(builder: DiagramBuilder, amplitude_m: float, period_s: float):
    """C++ primitives producing the breathing desired state [q, v] (m, m/s), returned as an output
    port: q = A (1 − cos ωt) / 2 = A/2 + (A/2) sin(ωt − π/2), v its rate (see
    ``drake_us.station.patient.breathing_displacement``)."""
    half = 0.5 * float(amplitude_m)
    omega = 2.0 * np.pi / float(period_s)
    sine = builder.AddNamedSystem("breathing", Sine([half], [omega], [-0.5 * np.pi], True))
    offset = builder.AddNamedSystem("breathing_offset", ConstantVectorSource([half]))
    adder = builder.AddNamedSystem("breathing_sum", Adder(2, 1))
    mux = builder.AddNamedSystem("breathing_state", Multiplexer([1, 1]))
    builder.Connect(sine.get_output_port(0), adder.get_input_port(0))
    builder.Connect(offset.get_output_port(), adder.get_input_port(1))
    builder.Connect(adder.get_output_port(), mux.get_input_port(0))
    builder.Connect(sine.get_output_port(1), mux.get_input_port(1))
    return mux.get_output_port()


# --------------------------------------------------------------------------- the station


def MakeScanStation(
    scenario: Scenario,
    meshcat=None,
    *,
    patient=None,
    renderer=None,
    hardware: bool | None = None,
) -> Diagram:
    """Builds the simulated scan station for ``scenario`` (see the module docstring for ports),
    or, with ``hardware=True`` (default: whether the scenario has a ``hardware:`` section), the
    hardware station behind the same ports (``drake_us.station.hardware.MakeHardwareStation``).

    Args:
      scenario: a validated ``Scenario`` (``load_scenario``).
      meshcat: a ``pydrake.geometry.Meshcat`` to draw into; if None and ``scenario.meshcat.enabled``
        one is created bound to localhost.
      patient: the anatomy's patient (``drake_us.anatomy.make_patient(volunteer)`` by default);
        must provide the contact law (``effective_modulus_pa``, ``compliant_thickness_m``,
        ``contact_area_m2``, ``indentation_m``), the skin radius ``torso_radius_m`` and
        ``depth_below_skin_m``.
      renderer: ``render(q_SP, p_SP, force_N) -> (image, labels)``; by default
        ``drake_us.ultrasound.UltrasoundSimulator(patient, ProbeSpec())``.

    The arm starts at the start pose (IK): the vertical pose at the scan site, or the scenario's
    ``placement``, its default command equal to it; the diagram's
    subsystems are named ``plant``, ``scene_graph``, ``iiwa_driver``, ``ft_sensor``,
    ``probe_pose``, ``ultrasound_probe``.
    """
    validate_scenario(scenario)
    if hardware is None:
        hardware = scenario.hardware is not None
    if hardware:
        return MakeHardwareStation(scenario, meshcat, patient=patient)
    if patient is None:
        patient = default_patient(scenario.volunteer)
    if renderer is None:
        renderer = default_renderer(patient)

    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlant(scenario.plant_config, builder)
    iiwa, holder = add_arm(plant)
    X_WS0 = start_pose_world(scenario.volunteer, patient)
    X_WP0 = X_WS0.multiply(placement_start_pose_S(scenario.placement, patient.torso_radius_m,
                                                  FACE_SIZE_M))
    bed = make_parser(plant).AddModels(url=BED_URL)[0]
    X = scan_frame_in_world(scenario.volunteer, patient)
    plant.WeldFrames(
        plant.world_frame(), plant.GetFrameByName("bed", bed),
        RigidTransform(RotationMatrix.MakeZRotation(np.pi / 2), [X[0, 3], X[1, 3], BED_TOP_Z]),
    )
    handles = add_patient(plant, scenario, patient, X_WS0)

    arm_plant = make_arm_plant()
    q0, ok = solve_start_pose(arm_plant, X_WP0)
    if not ok:
        raise StationError(
            f"volunteer {scenario.volunteer}: the start pose (placement {scenario.placement}) "
            "is not reachable within the iiwa's joint limits"
        )
    pd_gains = None
    if scenario.arm_implicit_pd and scenario.iiwa_driver.control_mode != "torque_only":
        pd_gains = plant_pd_gains(arm_plant, q0, scenario.iiwa_driver)
        arm_actuators = [plant.get_mutable_joint_actuator(JointActuatorIndex(i))
                         for i in range(plant.num_actuators())]
        arm_actuators = [a for a in arm_actuators if a.model_instance() == iiwa]
        for a, kp, kd in zip(arm_actuators, *pd_gains, strict=True):
            a.set_controller_gains(PdControllerGains(p=kp, d=kd))
    plant.Finalize()

    # Collisions: the torso rests on the bed (filtered); only the probe face touches the patient.
    manager = scene_graph.collision_filter_manager()
    face_id = plant.GetCollisionGeometriesForBody(plant.GetBodyByName("probe", holder))[0]
    torso_set = GeometrySet(plant.GetCollisionGeometriesForBody(handles.torso))
    bed_set = GeometrySet(plant.GetCollisionGeometriesForBody(plant.GetBodyByName("bed", bed)))
    manager.Apply(CollisionFilterDeclaration().ExcludeBetween(torso_set, bed_set))
    arm_ids = []
    for body in plant.GetBodyIndices(iiwa) + plant.GetBodyIndices(holder):
        arm_ids += plant.GetCollisionGeometriesForBody(plant.get_body(body))
    arm_set = GeometrySet(arm_ids)
    # The primitive link shapes overlap near the joints: no self-collision inside the arm.
    manager.Apply(CollisionFilterDeclaration().ExcludeWithin(arm_set))
    if not scenario.arm_collisions:
        arm_set = GeometrySet([g for g in arm_ids if g != face_id])
        manager.Apply(CollisionFilterDeclaration().ExcludeBetween(arm_set, torso_set))
        manager.Apply(CollisionFilterDeclaration().ExcludeBetween(arm_set, bed_set))

    plant.SetDefaultPositions(iiwa, q0)

    # Arm driver: Drake's SimIiwaDriver's law (inverse dynamics on the arm+holder model), built
    # discrete (drake_us.station.sim_driver): no continuous state, so no integrator between the
    # discrete events; Drake's own SimIiwaDriver for torque_only. With arm_implicit_pd the plant's
    # PD actuators take the law's PD part (implicit in SAP/lagged).
    if scenario.iiwa_driver.control_mode == "torque_only":
        driver = SimIiwaDriver.AddToBuilder(builder, plant, iiwa, scenario.iiwa_driver,
                                            arm_plant)
    else:
        driver = AddDiscreteSimIiwaDriver(builder, plant, iiwa, scenario.iiwa_driver, arm_plant,
                                          scenario.plant_config.time_step, pd_gains)
    driver.set_name("iiwa_driver")
    builder.ExportInput(driver.GetInputPort("position"), "iiwa.position")
    if driver.HasInputPort("torque"):
        builder.ExportInput(driver.GetInputPort("torque"), "iiwa.feedforward_torque")
    for name in ("position_commanded", "position_measured", "velocity_estimated",
                 "state_estimated", "torque_commanded", "torque_measured", "torque_external"):
        if driver.HasOutputPort(name):
            builder.ExportOutput(driver.GetOutputPort(name), f"iiwa.{name}")

    # Patient breathing (PD-driven prismatic joint; gravity of the torso held by feed-forward).
    if handles.breathing_joint is not None:
        b = scenario.patient.breathing
        if any(f.group == "patient" for f in scenario.faults):
            # Breathing with the injected patient motion (drake_us.control.faults).
            motion = builder.AddNamedSystem("breathing", PatientMotionSource(
                b.amplitude_m, b.period_s, scenario.faults))
            desired = motion.get_output_port()
        else:
            desired = add_breathing_source(builder, b.amplitude_m, b.period_s)
        builder.Connect(desired, plant.get_desired_state_input_port(handles.instance))
        g = -float(plant.gravity_field().gravity_vector()[2])
        hold = builder.AddSystem(ConstantVectorSource([b.torso_mass_kg * g]))
        hold.set_name("torso_weight_feedforward")
        builder.Connect(hold.get_output_port(), plant.get_actuation_input_port(handles.instance))

    # F/T sensor on the ft_sensor -> probe weld, noise from a RandomSource (state in the context).
    ft_cfg = scenario.ft_sensor
    ft = builder.AddSystem(FtSensor(
        plant, plant.GetJointByName("ft_sensor_weld", holder), ft_cfg.rate_hz,
        ft_cfg.resolution, ft_cfg.noise_std, ft_cfg.bias_drift_std,
        ft_average_samples(ft_cfg, scenario.plant_config.time_step),
    ))
    ft.set_name("ft_sensor")
    noise = builder.AddSystem(
        RandomSource(RandomDistribution.kGaussian, 12, 1.0 / ft_cfg.rate_hz)
    )
    noise.set_name("ft_noise")
    builder.Connect(noise.get_output_port(), ft.GetInputPort("noise"))
    builder.Connect(plant.get_body_poses_output_port(), ft.GetInputPort("body_poses"))
    builder.Connect(plant.get_reaction_forces_output_port(), ft.GetInputPort("reaction_forces"))
    builder.ExportOutput(ft.GetOutputPort("wrench_T"), "ft.wrench_T")
    builder.ExportOutput(ft.GetOutputPort("wrench_T_true"), "ft.wrench_T_true")

    # IMU (ICM-20948 on the probe clamp): Drake's ideal gyroscope and accelerometer on frame imu.
    imu = plant.GetFrameByName("imu", holder)
    X_B_imu = imu.GetFixedPoseInBodyFrame()
    gyro = builder.AddNamedSystem("imu_gyroscope", Gyroscope(imu.body(), X_B_imu))
    accel = builder.AddNamedSystem("imu_accelerometer", Accelerometer(
        imu.body(), X_B_imu, plant.gravity_field().gravity_vector()))
    for sensor in (gyro, accel):
        builder.Connect(plant.get_body_poses_output_port(), sensor.GetInputPort("body_poses"))
        builder.Connect(plant.get_body_spatial_velocities_output_port(),
                        sensor.GetInputPort("body_spatial_velocities"))
    builder.Connect(plant.get_body_spatial_accelerations_output_port(),
                    accel.GetInputPort("body_spatial_accelerations"))
    builder.ExportOutput(gyro.GetOutputPort("measurement"), "imu.angular_velocity")
    builder.ExportOutput(accel.GetOutputPort("measurement"), "imu.acceleration")

    # Probe pose in S.
    P = plant.GetFrameByName("probe_face", holder)
    pose = builder.AddSystem(RelativeFramePose(plant, handles.frame_S, P))
    pose.set_name("probe_pose")
    builder.Connect(plant.get_body_poses_output_port(), pose.GetInputPort("body_poses"))
    builder.ExportOutput(pose.GetOutputPort("pose"), "probe.pose_S")

    # Ultrasound probe.
    pad_id = plant.GetCollisionGeometriesForBody(plant.GetBodyByName("probe", holder))[0]
    us = builder.AddSystem(UltrasoundProbe(
        renderer, patient, plant, pad_id, handles.frame_S, scenario.probe.image_rate_hz,
    ))
    us.set_name("ultrasound_probe")
    builder.Connect(pose.GetOutputPort("pose"), us.GetInputPort("probe_pose_S"))
    builder.Connect(plant.get_contact_results_output_port(), us.GetInputPort("contact_results"))
    builder.Connect(plant.get_body_poses_output_port(), us.GetInputPort("body_poses"))
    builder.ExportOutput(us.GetOutputPort("image"), "ultrasound.image")
    builder.ExportOutput(us.GetOutputPort("labels"), "ultrasound.labels")
    builder.ExportOutput(us.GetOutputPort("contact"), "ultrasound.contact")

    builder.ExportOutput(plant.get_state_output_port(), "plant.state")
    builder.ExportOutput(plant.get_contact_results_output_port(), "plant.contact_results")
    builder.ExportOutput(plant.get_body_poses_output_port(), "plant.body_poses")
    builder.ExportOutput(scene_graph.get_query_output_port(), "scene_graph.query")

    if meshcat is None and scenario.meshcat.enabled:
        meshcat = make_meshcat(scenario.meshcat)
    if meshcat is not None:
        add_station_visualization(
            builder, plant, scene_graph, meshcat, scenario.meshcat, handles.frame_S, P,
            us, renderer,
        )
    else:
        add_commanded_pose_sink(builder)

    diagram = builder.Build()
    diagram.set_name("scan_station")
    return diagram


def station_start_positions(diagram: Diagram) -> np.ndarray:
    """The arm's default (start-pose) joint positions of a built station (rad)."""
    return default_arm_positions(diagram.GetSubsystemByName("plant"))


def seed_station_context(diagram: Diagram, context, seed: int) -> None:
    """Draws every random source of the diagram (the F/T noise) from ``seed``.

    The random state lives in the context: the same seed reproduces a run exactly.
    """
    diagram.SetRandomContext(context, RandomGenerator(int(seed)))
