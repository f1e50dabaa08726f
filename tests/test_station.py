"""The scan station: scenario loading, patient contact law, F/T sensor model, ports, start-pose IK
for every volunteer, steady-state force, plant vs image compression, breathing, Meshcat."""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.geometry import HydroelasticContactRepresentation
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.analysis import Simulator

from drake_us.anatomy import make_patient
from drake_us.cohort import NUM_VOLUNTEERS
from drake_us.demos.sensors import FTSensorModel
from drake_us.station import (
    MakeScanStation,
    ScenarioError,
    dump_scenario,
    load_scenario,
    make_arm_plant,
    seed_station_context,
    solve_start_pose,
    start_pose_world,
    station_start_positions,
)
from drake_us.station.patient import matched_torso, scan_frame_in_world
from drake_us.station.press import build_press_diagram
from drake_us.station.station import FACE_AREA_M2, FACE_SIZE_M
from drake_us.systems.ft_sensor import gravity_compensated_wrench_T

# --------------------------------------------------------------------------- scenario


def test_scenarios_load_and_override():
    ci = load_scenario("ci")
    sim = load_scenario("sim")
    assert ci.patient.resolution_hint_m >= sim.patient.resolution_hint_m
    assert not ci.patient.breathing.enabled and sim.patient.breathing.enabled
    assert sim.probe.image_rate_hz == 10.0
    assert sim.iiwa_driver.control_mode == "position_and_torque"
    s = load_scenario("ci", scenario_text="{volunteer: 3}",
                      overrides=["patient.breathing.amplitude_m=0.002", "ft_sensor.rate_hz=200"])
    assert (s.volunteer, s.patient.breathing.amplitude_m, s.ft_sensor.rate_hz) == (3, 0.002, 200)
    again = load_scenario(scenario_text=dump_scenario(s))
    assert dump_scenario(again) == dump_scenario(s)


@pytest.mark.parametrize(
    "kw, needle",
    [
        ({"overrides": ["volunteer=25"]}, "volunteer"),
        ({"overrides": ["plant_config.time_step=-1"]}, "plant_config.time_step"),
        ({"overrides": ["ft_sensor.noise_std=[1, 2]"]}, "ft_sensor.noise_std"),
        ({"overrides": ["patient.no_such_field=1"]}, "no_such_field"),
        ({"overrides": ["novalue"]}, "key.path=value"),
        ({"overrides": ["controller.mpc.max_normal_acceleration=-1"]}, "max_normal_acceleration"),
        ({"filename": "no_such_scenario"}, "does not exist"),
    ],
)
def test_bad_scenarios_name_the_problem(kw, needle):
    with pytest.raises(ScenarioError, match=needle):
        load_scenario(kw.pop("filename", "ci"), **kw)


# --------------------------------------------------------------------------- numerics


def test_scan_frame_is_on_the_flank_with_z_into_the_body():
    X = scan_frame_in_world(13, make_patient(13))
    R = X[:3, :3]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(R[:, 2], [0, 0, -1])  # +z_S points down, into the body
    heights = [scan_frame_in_world(v)[2, 3] for v in range(1, NUM_VOLUNTEERS + 1)]
    assert np.ptp(heights) > 0.05  # S follows the volunteer's build


def test_matched_torso_modulus_gives_the_law_slope():
    p = make_patient(13)
    spec = matched_torso(p, p.torso_radius_m, FACE_AREA_M2, 0.4)
    slope = spec.force_N(0.011, FACE_AREA_M2) - spec.force_N(0.010, FACE_AREA_M2)
    assert slope / 0.001 == pytest.approx(p.contact_stiffness_n_per_m, rel=1e-9)
    with pytest.raises(ValueError, match="torso_radius_m"):
        matched_torso(p, -1.0, FACE_AREA_M2, 0.4)


def test_ft_quantisation_and_gravity_compensation():
    res = [1 / 80, 1 / 80, 1 / 40, 1 / 1333, 1 / 1333, 1 / 1333]
    q = FTSensorModel(resolution=tuple(res)).quantise(
        [0.0126, -0.0061, 0.037, 0.0, 0.0011, -0.0004])
    np.testing.assert_allclose(q, [0.0125, -0.0, 0.025, 0.0, 1 / 1333, -1 / 1333])
    # A probe hanging still, T tilted 30 deg: the weld carries its weight; compensated reading 0.
    R_WT = RotationMatrix.MakeXRotation(np.pi + 0.5).matrix()
    m, p_com, g = 0.35, np.array([0.0, 0.0, 0.07]), np.array([0.0, 0.0, -9.81])
    w_T = R_WT.T @ (m * g)
    reaction_T = -np.concatenate([w_T, np.cross(p_com, w_T)])
    np.testing.assert_allclose(
        gravity_compensated_wrench_T(reaction_T, R_WT, m, p_com, g), np.zeros(6), atol=1e-12
    )
    # plus pressing 10 N along +z_T on the face centre 0.135 m below T: fz = 10, no torque
    contact_on_probe = np.array([0, 0, -10.0])
    react = reaction_T - np.concatenate([contact_on_probe,
                                         np.cross([0, 0, 0.135], contact_on_probe)])
    np.testing.assert_allclose(gravity_compensated_wrench_T(react, R_WT, m, p_com, g),
                               [0, 0, 10, 0, 0, 0], atol=1e-12)


def test_sensor_step_adds_bias_walk_and_noise():
    rng = np.random.default_rng(0)
    bias = np.zeros(6)
    samples = []
    model = FTSensorModel(resolution=(0.0,) * 6, noise_std=(0.02,) * 6, bias_drift_std=(0.01,) * 6)
    for _ in range(2000):
        n = rng.standard_normal(12)
        bias, s = model.sample(np.ones(6), bias, n[:6], n[6:], 0.01)
        samples.append(s - bias)
    samples = np.array(samples)
    assert np.std(samples[:, 0]) == pytest.approx(0.02, rel=0.1)
    assert np.mean(samples[:, 0]) == pytest.approx(1.0, abs=0.003)
    assert np.abs(bias).max() > 0  # the bias wandered


# --------------------------------------------------------------------------- IK


def test_start_pose_reachable_for_every_volunteer():
    arm = make_arm_plant()
    ctx = arm.CreateDefaultContext()
    P = arm.GetFrameByName("probe_face")
    lo, hi = arm.GetPositionLowerLimits(), arm.GetPositionUpperLimits()
    for v in range(1, NUM_VOLUNTEERS + 1):
        X = start_pose_world(v, make_patient(v))
        q, ok = solve_start_pose(arm, X)
        assert ok, f"volunteer {v}"
        assert np.all(q >= lo - 1e-9) and np.all(q <= hi + 1e-9), f"volunteer {v}: {q}"
        arm.SetPositions(ctx, q)
        X_got = P.CalcPoseInWorld(ctx)
        assert np.linalg.norm(X_got.translation() - X.translation()) < 2e-4, f"volunteer {v}"
        angle = X_got.rotation().InvertAndCompose(X.rotation()).ToAngleAxis().angle()
        assert angle < 2e-3, f"volunteer {v}"


# --------------------------------------------------------------------------- plant contact law


def _contact_force_at_depth(station, context, depth_m, tilt_rad=0.0, y_m=0.0):
    """Total normal force (N) of the plant's hydroelastic contact with the face at ``depth_m``."""
    plant = station.GetSubsystemByName("plant")
    sg = station.GetSubsystemByName("scene_graph")
    pc = plant.GetMyMutableContextFromRoot(context)
    patient = make_patient(13)
    X_WS = start_pose_world(13, patient)
    p_skin = patient.skin_point_S(0.0, y_m)
    X_SP = RigidTransform(RotationMatrix.MakeXRotation(tilt_rad), p_skin + [0, 0, depth_m])
    q, ok = solve_start_pose(make_arm_plant(), X_WS.multiply(X_SP),
                             station_start_positions(station))
    assert ok
    plant.SetPositions(pc, plant.GetModelInstanceByName("iiwa14"), q)
    query = sg.get_query_output_port().Eval(sg.GetMyContextFromRoot(context))
    f = np.zeros(3)
    surfaces, points = query.ComputeContactSurfacesWithFallback(
        HydroelasticContactRepresentation.kPolygon)
    assert not points  # only the face touches anything
    for s in surfaces:
        m = s.poly_mesh_W()
        for i in range(m.num_faces()):
            f += m.area(i) * s.poly_e_MN().EvaluateCartesian(i, m.element_centroid(i)) * (
                m.face_normal(i))
    return abs(f @ X_WS.rotation().matrix()[:, 2])


def test_plant_force_indentation_matches_tissue_law():
    patient = make_patient(13)
    scenario = load_scenario("ci", overrides=["patient.resolution_hint_m=0.01"])
    station = MakeScanStation(scenario, patient=patient, renderer=_FlatRenderer())
    context = station.CreateDefaultContext()
    k = patient.contact_stiffness_n_per_m
    F = {d: _contact_force_at_depth(station, context, d) for d in (0.004, 0.008, 0.012)}
    # the slope is the tissue law's E A / h
    assert (F[0.012] - F[0.008]) / 0.004 == pytest.approx(k, rel=0.03)
    assert (F[0.008] - F[0.004]) / 0.004 == pytest.approx(k, rel=0.03)
    # the offset: the flat face's mean sag across the curved skin (w^2 / 24R) plus the compliant
    # mesh's chords lying a little inside the true skin; a fraction of a millimetre
    sag = FACE_SIZE_M[1] ** 2 / (24 * patient.torso_radius_m)
    for d, f in F.items():
        offset = d - f / k
        assert sag - 1e-5 < offset < sag + 0.25e-3, (d, offset)
    # tilted 5 deg about the array axis, 1 cm off the crest: the same law within 5 %
    f = _contact_force_at_depth(station, context, 0.008, tilt_rad=0.087, y_m=0.01)
    assert f == pytest.approx(F[0.008], rel=0.05)


class _FlatRenderer:
    """Test double for the B-mode renderer (keeps the structural tests fast)."""

    def __init__(self):
        self.calls = []

    def render(self, q_SP, p_SP, force_N):
        self.calls.append((np.array(q_SP), np.array(p_SP), float(force_N)))
        img = np.full((224, 224), min(int(force_N * 10), 255), np.uint8)
        return img, np.zeros((224, 224), np.uint8)


# --------------------------------------------------------------------------- closed loop


PORTS_IN = {"iiwa.position", "iiwa.feedforward_torque", "probe.commanded_pose_S"}
PORTS_OUT = {
    "iiwa.position_commanded", "iiwa.position_measured", "iiwa.velocity_estimated",
    "iiwa.state_estimated", "iiwa.torque_commanded", "iiwa.torque_measured",
    "iiwa.torque_external", "ft.wrench_T", "ft.wrench_T_true", "probe.pose_S",
    "ultrasound.image", "ultrasound.labels", "ultrasound.contact", "plant.state",
    "plant.contact_results", "plant.body_poses", "scene_graph.query", "imu.angular_velocity",
    "imu.acceleration",
}


@pytest.fixture(scope="module")
def pressed():
    """Volunteer 13, ci.yaml, the real renderer, 10 N commanded for 3 s; samples of the last s."""
    scenario = load_scenario("ci")
    diagram, station, _ = build_press_diagram(scenario, 10.0)
    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    seed_station_context(diagram, ctx, scenario.random_seed)
    sim.AdvanceTo(2.0)
    sc = station.GetMyContextFromRoot(ctx)
    fz, contact, frames = [], [], []
    for t in np.arange(2.05, 3.0001, 0.05):
        sim.AdvanceTo(t)
        fz.append(station.GetOutputPort("ft.wrench_T").Eval(sc)[2])
        contact.append(station.GetOutputPort("ultrasound.contact").Eval(sc).copy())
    image = np.asarray(station.GetOutputPort("ultrasound.image").Eval(sc).data)[:, :, 0].copy()
    labels = np.asarray(station.GetOutputPort("ultrasound.labels").Eval(sc).data)[:, :, 0].copy()
    pose = station.GetOutputPort("probe.pose_S").Eval(sc).copy()
    tau_ext = station.GetOutputPort("iiwa.torque_external").Eval(sc).copy()
    accel = station.GetOutputPort("imu.acceleration").Eval(sc).copy()
    frames = station.GetSubsystemByName("ultrasound_probe").GetOutputPort("frame_index").Eval(
        station.GetSubsystemByName("ultrasound_probe").GetMyContextFromRoot(ctx))[0]
    return dict(station=station, fz=np.array(fz), contact=np.array(contact), image=image,
                labels=labels, pose=pose, tau_ext=tau_ext, frames=frames, accel=accel)


def test_station_ports(pressed):
    st = pressed["station"]
    assert {st.get_input_port(i).get_name() for i in range(st.num_input_ports())} == PORTS_IN
    assert PORTS_OUT <= {st.get_output_port(i).get_name() for i in range(st.num_output_ports())}


def test_steady_state_force_matches_command(pressed):
    fz = pressed["fz"]
    assert abs(fz.mean() - 10.0) < 0.5  # within 5 %
    assert np.all(np.abs(fz - 10.0) < 0.5)
    # the contact the renderer used carries the same force
    assert pressed["contact"][-1, 0] == pytest.approx(10.0, rel=0.05)
    # the arm feels it: external joint torques are not zero
    assert np.abs(pressed["tau_ext"]).max() > 0.5


def test_plant_and_image_compression_agree(pressed):
    force, depth_plant, depth_image = pressed["contact"][-1]
    patient = make_patient(13)
    assert depth_image == pytest.approx(patient.indentation_m(force), rel=1e-9)
    # plant: face-centre depth below the anatomy's skin; the difference is the flat face's mean
    # sag across the curved skin plus the compliant mesh's chord sag (docs/station.md)
    assert abs(depth_plant - depth_image) < 0.5e-3
    assert depth_plant > 0.5 * patient.indentation_m(10.0)


def test_probe_stays_vertical_and_images_are_rendered(pressed):
    pose = pressed["pose"]
    assert 2 * np.degrees(np.arccos(min(1.0, abs(pose[0])))) < 3.0  # within 3 deg of vertical
    assert np.hypot(pose[4], pose[5]) < 0.01
    # the IMU at rest on a vertical probe (z_imu down) feels gravity's reaction along -z_imu
    np.testing.assert_allclose(pressed["accel"], [0, 0, -9.81], atol=0.2)
    assert pressed["frames"] == pytest.approx(30, abs=1)  # 10 Hz for 3 s
    image, labels = pressed["image"], pressed["labels"]
    assert image.shape == (224, 224) and image.dtype == np.uint8
    assert image.mean() > 5 and (labels > 0).mean() > 0.3  # coupled: tissue in view


@pytest.mark.parametrize("time_step", [0.005, 0.01])
def test_breathing_moves_the_torso(time_step):
    scenario = load_scenario("ci", overrides=["patient.breathing.enabled=true",
                                              "patient.breathing.amplitude_m=0.006",
                                              "patient.breathing.period_s=1.0",
                                              f"plant_config.time_step={time_step}"])
    renderer = _FlatRenderer()
    station = MakeScanStation(scenario, patient=make_patient(13), renderer=renderer)
    sim = Simulator(station)
    ctx = sim.get_mutable_context()
    q0 = station_start_positions(station)
    arm = make_arm_plant()
    lifted, _ = solve_start_pose(arm, start_pose_world(13).multiply(RigidTransform([0, 0, -0.03])),
                                 q0)
    station.GetInputPort("iiwa.position").FixValue(ctx, lifted)
    station.GetInputPort("iiwa.feedforward_torque").FixValue(ctx, np.zeros(7))
    plant = station.GetSubsystemByName("plant")
    joint = plant.GetJointByName("patient_breathing")
    sim.AdvanceTo(0.25)  # a quarter period: half way
    assert joint.get_translation(plant.GetMyContextFromRoot(ctx)) == pytest.approx(0.003,
                                                                                   abs=0.0005)
    sim.AdvanceTo(0.5)  # half a period: fully inhaled
    up = joint.get_translation(plant.GetMyContextFromRoot(ctx))
    sim.AdvanceTo(1.0)
    down = joint.get_translation(plant.GetMyContextFromRoot(ctx))
    assert up == pytest.approx(0.006, abs=0.0005)
    assert abs(down) < 0.0005
    # no contact (probe lifted 3 cm): the renderer saw zero force
    assert max(c[2] for c in renderer.calls) == 0.0


def test_meshcat_records_standalone_html(tmp_path):
    from drake_us.station.visualization import IMAGE_PATH, make_meshcat, save_recording

    scenario = load_scenario("ci", overrides=["meshcat.html_path=x.html"])
    meshcat = make_meshcat(scenario.meshcat)
    assert meshcat.web_url().startswith("http://localhost")
    station = MakeScanStation(scenario, meshcat, patient=make_patient(13),
                              renderer=_FlatRenderer())
    sim = Simulator(station)
    ctx = sim.get_mutable_context()
    station.GetInputPort("iiwa.position").FixValue(ctx, station_start_positions(station))
    station.GetInputPort("iiwa.feedforward_torque").FixValue(ctx, np.zeros(7))
    station.GetInputPort("probe.commanded_pose_S").FixValue(ctx, [1, 0, 0, 0, 0, 0, 0.002])
    sim.AdvanceTo(0.25)
    assert meshcat.HasPath(IMAGE_PATH)
    assert meshcat.HasPath("ultrasound/commanded_probe")
    out = save_recording(meshcat, tmp_path / "scan.html")
    text = out.read_text()
    assert text.lstrip().lower().startswith("<!doctype html") or "<html" in text[:1000].lower()
    assert len(text) > 10_000


def test_ft_noise_lives_in_the_context_and_follows_the_seed():
    scenario = load_scenario("ci", overrides=["ft_sensor.rate_hz=100"])
    station = MakeScanStation(scenario, patient=make_patient(13), renderer=_FlatRenderer())
    q0 = station_start_positions(station)

    def trace(seed):
        sim = Simulator(station)
        ctx = sim.get_mutable_context()
        seed_station_context(station, ctx, seed)
        station.GetInputPort("iiwa.position").FixValue(ctx, q0)
        station.GetInputPort("iiwa.feedforward_torque").FixValue(ctx, np.zeros(7))
        out = []
        for t in np.arange(0.05, 0.3, 0.01):
            sim.AdvanceTo(t)
            out.append(station.GetOutputPort("ft.wrench_T").Eval(ctx).copy())
        return np.array(out)

    a, b, c = trace(1), trace(1), trace(2)
    np.testing.assert_array_equal(a, b)  # same seed, same readings: no hidden Python state
    assert np.any(a != c)
    # readings sit on the ATI Gamma's resolution grid
    np.testing.assert_allclose(a[:, 2] * 40, np.round(a[:, 2] * 40), atol=1e-9)


def _press_fz(diagram, station) -> np.ndarray:
    """fz (N) of a pressed station, every 0.1 s from 2.1 to 3.0 s."""
    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    seed_station_context(diagram, ctx, 0)
    sim.AdvanceTo(2.0)
    sc = station.GetMyContextFromRoot(ctx)
    fz = []
    for t in np.arange(2.1, 3.0001, 0.1):
        sim.AdvanceTo(t)
        fz.append(station.GetOutputPort("ft.wrench_T").Eval(sc)[2])
    return np.array(fz)


def test_sim_scenario_step_holds_the_force_too():
    """sim.yaml with the coarser 10 ms step (breathing off here) gives the same steady state."""
    scenario = load_scenario("sim", overrides=["meshcat.enabled=false",
                                               "patient.breathing.enabled=false",
                                               "plant_config.time_step=0.01"])
    assert scenario.plant_config.time_step == 0.01
    diagram, station, _ = build_press_diagram(scenario, 10.0, renderer=_FlatRenderer())
    assert np.all(np.abs(_press_fz(diagram, station) - 10.0) < 0.5)


def test_implicit_pd_station_holds_the_force_at_10ms():
    """arm_implicit_pd: the plant's PD actuators carry the driver's PD part (SAP, implicit);
    breathing off (the press loop's breathing sway, ±0.8 N, is the same with either driver)."""
    scenario = load_scenario("sim", overrides=["meshcat.enabled=false", "arm_implicit_pd=true",
                                               "patient.breathing.enabled=false",
                                               "plant_config.time_step=0.01",
                                               "iiwa_driver.lcm_status_period=0.01"])
    diagram, station, _ = build_press_diagram(scenario, 10.0, renderer=_FlatRenderer())
    plant = station.GetSubsystemByName("plant")
    iiwa = plant.GetModelInstanceByName("iiwa14")
    assert all(plant.get_joint_actuator(i).has_controller()
               for i in plant.GetJointActuatorIndices(iiwa))
    assert np.all(np.abs(_press_fz(diagram, station) - 10.0) < 0.5)
    with pytest.raises(ScenarioError, match="arm_implicit_pd"):
        load_scenario("sim", overrides=["arm_implicit_pd=true",
                                        "plant_config.discrete_contact_approximation=tamsi"])


def test_position_only_driver_has_no_torque_input():
    scenario = load_scenario("ci", overrides=["iiwa_driver.control_mode=position_only"])
    station = MakeScanStation(scenario, patient=make_patient(2), renderer=_FlatRenderer())
    names = {station.get_input_port(i).get_name() for i in range(station.num_input_ports())}
    assert names == {"iiwa.position", "probe.commanded_pose_S"}
    sim = Simulator(station)
    ctx = sim.get_mutable_context()
    station.GetInputPort("iiwa.position").FixValue(ctx, station_start_positions(station))
    sim.AdvanceTo(0.2)  # holds the start pose
    q = station.GetOutputPort("iiwa.position_measured").Eval(ctx)
    np.testing.assert_allclose(q, station_start_positions(station), atol=2e-3)


def _swinging_wrist_force(overrides: list[str]) -> np.ndarray:
    """|f| (N) read by the station's sensor with the probe 3 cm clear of the patient while the
    wrist joint follows a 10 ms command staircase of a 0.5 Hz, 0.6 rad swing (a scan
    controller's command); samples every 10 ms from 0.5 to 1.5 s."""
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import Adder, ConstantVectorSource, Sine, ZeroOrderHold

    scenario = load_scenario("ci", overrides=["ft_sensor.rate_hz=100",
                                              "ft_sensor.noise_std=[0, 0, 0, 0, 0, 0]",
                                              "ft_sensor.bias_drift_std=[0, 0, 0, 0, 0, 0]",
                                              *overrides])
    b = DiagramBuilder()
    station = b.AddSystem(MakeScanStation(scenario, patient=make_patient(13),
                                          renderer=_FlatRenderer()))
    lifted, ok = solve_start_pose(make_arm_plant(), start_pose_world(13).multiply(
        RigidTransform([0, 0, -0.03])), station_start_positions(station))
    assert ok
    swing = b.AddSystem(Sine(np.r_[np.zeros(4), 0.3, 0.3, 0.6], np.full(7, np.pi), np.zeros(7), 7))
    offset = b.AddSystem(ConstantVectorSource(lifted))
    add = b.AddSystem(Adder(2, 7))
    hold = b.AddSystem(ZeroOrderHold(0.01, 7))
    b.Connect(swing.get_output_port(0), add.get_input_port(0))
    b.Connect(offset.get_output_port(), add.get_input_port(1))
    b.Connect(add.get_output_port(), hold.get_input_port())
    b.Connect(hold.get_output_port(), station.GetInputPort("iiwa.position"))
    tau = b.AddSystem(ConstantVectorSource(np.zeros(7)))
    b.Connect(tau.get_output_port(), station.GetInputPort("iiwa.feedforward_torque"))
    diagram = b.Build()
    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    sc = station.GetMyContextFromRoot(ctx)
    out = []
    for t in np.arange(0.5, 1.5001, 0.01):
        sim.AdvanceTo(t)
        out.append(np.linalg.norm(station.GetOutputPort("ft.wrench_T").Eval(sc)[:3]))
    return np.array(out)


def test_sensor_reads_no_force_clear_of_the_patient_while_the_arm_moves():
    """Out of contact the reading is the probe's inertial load only: a few tenths of a newton.
    Regression: with the driver differentiating the 10 ms commands at 5 ms and the sensor taking
    the instantaneous value every other 5 ms step, it read a steady +1.2 N, so CONTACT_LOST
    (0.5 N) never fired after a lift-off (docs/station.md)."""
    f = _swinging_wrist_force([])
    assert f.max() < 0.6, f.max()
    # the driver's step-rate ringing (commands differentiated at 5 ms) is several newtons; the
    # sensor's averaging over its 10 ms period takes it out of the reading
    ringing = ["controller.period_s=0.005", "iiwa_driver.lcm_status_period=0.005"]
    assert _swinging_wrist_force([*ringing, "ft_sensor.average=false"]).max() > 2.0
    assert _swinging_wrist_force(ringing).max() < 0.6


def test_driver_command_period_shorter_than_the_controllers_is_refused():
    with pytest.raises(ScenarioError, match="iiwa_driver.lcm_status_period.*controller.period_s"):
        load_scenario("ci", overrides=["iiwa_driver.lcm_status_period=0.005"])


def test_ft_averages_one_true_wrench_per_plant_step():
    from drake_us.station.scenario import FtSensorConfig
    from drake_us.station.station import ft_average_samples
    from drake_us.systems.ft_sensor import FtSensor

    assert ft_average_samples(FtSensorConfig(rate_hz=100), 0.005) == 2
    assert ft_average_samples(FtSensorConfig(rate_hz=50), 0.005) == 4
    assert ft_average_samples(FtSensorConfig(rate_hz=100), 0.01) == 1
    assert ft_average_samples(FtSensorConfig(rate_hz=100), 0.003) == 4  # 2.5 ms sub-samples
    assert ft_average_samples(FtSensorConfig(rate_hz=100, average=False), 0.005) == 1
    station = MakeScanStation(load_scenario("ci"), patient=make_patient(13),
                              renderer=_FlatRenderer())
    plant = station.GetSubsystemByName("plant")
    joint = plant.GetJointByName("ft_sensor_weld")
    with pytest.raises(ValueError, match="average_samples"):
        FtSensor(plant, joint, 100.0, average_samples=0)
    # the sensor's written-out true wrench is gravity_compensated_wrench_T of the same inputs
    ft = station.GetSubsystemByName("ft_sensor")
    ctx = station.CreateDefaultContext()
    pc = plant.GetMyContextFromRoot(ctx)
    q = station_start_positions(station) + np.array([0.3, -0.2, 0.4, 0.5, -0.6, 0.7, 0.8])
    plant.SetPositions(pc, plant.GetModelInstanceByName("iiwa14"), q)
    fc = ft.GetMyContextFromRoot(ctx)
    probe = joint.child_body()
    X_WT = plant.EvalBodyPoseInWorld(pc, probe).multiply(
        joint.frame_on_child().GetFixedPoseInBodyFrame())
    F = plant.get_reaction_forces_output_port().Eval(pc)[int(joint.index())]
    reaction = np.r_[F.translational(), F.rotational()]
    p_TCm = joint.frame_on_child().GetFixedPoseInBodyFrame().inverse().multiply(
        probe.default_com())
    expected = gravity_compensated_wrench_T(reaction, X_WT.rotation().matrix(),
                                            probe.default_mass(), p_TCm,
                                            plant.gravity_field().gravity_vector())
    assert np.abs(expected[:3]).max() > 0.5  # a tilted probe: the weight is not along z only
    np.testing.assert_allclose(ft.true_wrench(fc), expected, rtol=1e-12, atol=1e-12)


def test_probe_pose_and_true_wrench_are_computed_once_per_plant_state(monkeypatch):
    """The pose and the true wrench depend on the plant's outputs alone, not on time: a logger
    reading them after a step and the F/T sensor's update at the next step (same state, later
    time) share one computation through the ports' caches."""
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import LogVectorOutput

    from drake_us.systems.frame_pose import RelativeFramePose
    from drake_us.systems.ft_sensor import FtSensor

    calls = {"pose": 0, "wrench": 0}
    pose_calc, true_wrench = RelativeFramePose._calc, FtSensor.true_wrench

    def counted_pose(self, context, output):
        calls["pose"] += 1
        return pose_calc(self, context, output)

    def counted_wrench(self, context):
        calls["wrench"] += 1
        return true_wrench(self, context)

    monkeypatch.setattr(RelativeFramePose, "_calc", counted_pose)
    monkeypatch.setattr(FtSensor, "true_wrench", counted_wrench)
    scenario = load_scenario("ci", overrides=["ft_sensor.rate_hz=100"])  # 2 samples per 10 ms
    b = DiagramBuilder()
    station = b.AddSystem(MakeScanStation(scenario, patient=make_patient(13),
                                          renderer=_FlatRenderer()))
    for port in ("probe.pose_S", "ft.wrench_T_true"):  # the scan's loggers, at 100 Hz
        LogVectorOutput(station.GetOutputPort(port), b, 0.01)
    diagram = b.Build()
    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    sctx = station.GetMyContextFromRoot(ctx)
    station.GetInputPort("iiwa.position").FixValue(sctx, station_start_positions(station))
    station.GetInputPort("iiwa.feedforward_torque").FixValue(sctx, np.zeros(7))
    sim.AdvanceTo(0.2)
    steps = round(0.2 / scenario.plant_config.time_step)
    # every plant state once at most (the update of each step reads a new state), plus t = 0;
    # recomputed on each time change, the loggers' reads would double the 10 ms states' count
    assert calls["wrench"] <= steps + 2
    assert calls["pose"] <= steps + 2
    assert calls["wrench"] >= steps  # the sensor did sample every step
