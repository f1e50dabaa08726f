"""Drake LeafSystems over the drivers: F/T (LCM and Net F/T loopback, closed loop with watchdog),
video capture, watchdog, configuration."""

from __future__ import annotations

import math
import threading

import cv2
import numpy as np
import pytest
from pydrake.common.yaml import yaml_load_typed
from pydrake.lcm import DrakeLcm
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantVectorSource

from drake_us.geometry import quat_from_axis_angle, quat_multiply
from drake_us.hardware.config import (
    HardwareConfig,
    HardwareConfigError,
    make_video_source,
    make_wrench_source,
    validate_hardware_config,
)
from drake_us.hardware.gravity import FtCalibration
from drake_us.hardware.lcm_ft import LcmForceTorqueSource, publish_force_torque
from drake_us.hardware.mounting import SensorMounting
from drake_us.hardware.netft import CountsScale, MockNetFtServer, NetFtClient
from drake_us.hardware.systems import (
    ForceTorqueSensorSystem,
    LcmChannelAgeSystem,
    VideoCaptureSystem,
    WatchdogSystem,
)
from drake_us.hardware.video import CropRect, VideoCaptureSource
from drake_us.hardware.watchdog import LcmChannelMonitor

DOWN = quat_from_axis_angle([1.0, 0.0, 0.0], math.pi)
Q_TILT = quat_multiply(quat_from_axis_angle([0.0, 1.0, 0.0], 0.4), DOWN)
CAL = FtCalibration(bias=(0.5, -0.4, 1.1, 0.01, -0.02, 0.005), mass_kg=0.6,
                    com_T=(0.002, 0.001, 0.07))


class Clock:
    def __init__(self, t: float = 50.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


def _pose_source(builder, q):
    return builder.AddSystem(ConstantVectorSource(np.concatenate([q, [0.4, 0.0, 0.3]])))


def test_ft_system_compensates_and_flags_stale_over_lcm():
    lcm = DrakeLcm("memq://")
    clk = Clock()
    src = LcmForceTorqueSource(lcm, "FT", stale_after_s=0.05, clock=clk)
    b = DiagramBuilder()
    ft = b.AddSystem(ForceTorqueSensorSystem(src, CAL, rate_hz=100.0))
    b.Connect(_pose_source(b, Q_TILT).get_output_port(), ft.GetInputPort("pose_WT"))
    diagram = b.Build()
    sim = Simulator(diagram)
    ctx = ft.GetMyContextFromRoot(sim.get_mutable_context())
    assert ft.GetOutputPort("stale").Eval(ctx)[0] == 1.0
    assert math.isinf(ft.GetOutputPort("age_s").Eval(ctx)[0])
    contact = np.array([0.3, -0.2, 8.0, 0.02, 0.01, 0.0])
    raw = contact + CAL.load_wrench(Q_TILT)
    publish_force_torque(lcm, "FT", raw, 1)
    sim.AdvanceTo(0.015)
    np.testing.assert_allclose(ft.GetOutputPort("wrench_T").Eval(ctx), contact, atol=1e-12)
    np.testing.assert_allclose(ft.GetOutputPort("wrench_T_raw").Eval(ctx), raw, atol=1e-12)
    assert ft.GetOutputPort("stale").Eval(ctx)[0] == 0.0
    clk.t += 0.1  # nothing new for 100 ms
    sim.AdvanceTo(0.035)
    assert ft.GetOutputPort("stale").Eval(ctx)[0] == 1.0
    assert ft.GetOutputPort("age_s").Eval(ctx)[0] == pytest.approx(0.1)
    # A fresh context starts from "nothing received".
    sim2 = Simulator(diagram)
    ctx2 = ft.GetMyContextFromRoot(sim2.get_mutable_context())
    assert ft.GetOutputPort("stale").Eval(ctx2)[0] == 1.0


def test_ft_system_needs_pose_for_gravity_compensation():
    lcm = DrakeLcm("memq://")
    src = LcmForceTorqueSource(lcm, "FT", clock=Clock())
    sim = Simulator(ForceTorqueSensorSystem(src, CAL, rate_hz=100.0))
    publish_force_torque(lcm, "FT", np.zeros(6), 1)
    with pytest.raises(RuntimeError, match="pose_WT"):
        sim.AdvanceTo(0.015)


class DepthController(LeafSystem):
    """Test controller: integral force control of the probe depth into a spring-like patient;
    on ``hold`` it retracts. The 'arm' is the shared ``plant`` dict the mock sensor reads."""

    def __init__(self, plant: dict, target_n: float, gain: float, dt: float):
        super().__init__()
        self.plant = plant
        self.wrench = self.DeclareVectorInputPort("wrench_T", 6)
        self.hold = self.DeclareVectorInputPort("hold", 1)
        self.target, self.gain, self.dt = target_n, gain, dt
        self.x = self.DeclareDiscreteState(1)
        self.DeclarePeriodicDiscreteUpdateEvent(dt, 0.0, self.update)
        self.DeclareVectorOutputPort(
            "depth", 1, lambda c, o: o.SetFromVector(c.get_discrete_state(self.x).get_value()))

    def update(self, context, state):
        d = float(context.get_discrete_state(self.x).get_value()[0])
        if self.hold.Eval(context)[0] > 0.5:
            d = max(d - 0.05 * self.dt, -0.01)  # retract at 5 cm/s
        else:
            fz = float(self.wrench.Eval(context)[2])
            d += self.gain * (self.target - fz) * self.dt
        with self.plant["lock"]:
            self.plant["depth"] = d
            self.plant["log"].append((context.get_time(), d, self.plant.get("fz_true", 0.0)))
        state.get_mutable_vector(self.x).SetFromVector([d])


def test_closed_loop_over_loopback_and_watchdog_retracts_when_mock_stops():
    """About 1.8 s of real-time closed loop: controller -> shared 'arm' -> mock Net F/T (UDP)
    -> client -> gravity compensation -> controller. The mock then goes silent: the watchdog
    holds, the controller retracts."""
    k_spring = 2000.0  # N/m
    mount = SensorMounting(R_TS=((0, 1, 0), (1, 0, 0), (0, 0, -1)), sign=-1)
    plant = {"lock": threading.Lock(), "depth": 0.0, "log": []}

    def sensor_reading(t):
        with plant["lock"]:
            d = plant["depth"]
        fz = k_spring * max(d, 0.0)
        plant["fz_true"] = fz
        contact = np.array([0.0, 0.0, fz, 0.0, 0.0, 0.0])
        return mount.from_T(contact + CAL.load_wrench(Q_TILT))  # what the real sensor sends

    scale = CountsScale(1_000_000, 1_000_000)
    with MockNetFtServer(sensor_reading, scale, rate_hz=500) as srv:
        client = NetFtClient(*srv.address, scale=scale, mounting=mount, stale_after_s=0.05,
                             restart_after_s=0.1)
        b = DiagramBuilder()
        ft = b.AddSystem(ForceTorqueSensorSystem(client, CAL, rate_hz=200.0))
        b.Connect(_pose_source(b, Q_TILT).get_output_port(), ft.GetInputPort("pose_WT"))
        wd = b.AddSystem(WatchdogSystem({"ft": 0.25}, startup_grace_s=0.3, rate_hz=100.0))
        b.Connect(ft.GetOutputPort("age_s"), wd.GetInputPort("ft_age_s"))
        ctrl = b.AddSystem(DepthController(plant, target_n=6.0, gain=0.02, dt=0.01))
        b.Connect(ft.GetOutputPort("wrench_T"), ctrl.wrench)
        b.Connect(wd.GetOutputPort("hold"), ctrl.hold)
        sim = Simulator(b.Build())
        sim.set_target_realtime_rate(1.0)
        root = sim.get_mutable_context()
        try:
            sim.AdvanceTo(1.0)
            fz = ft.GetOutputPort("wrench_T").Eval(ft.GetMyContextFromRoot(root))[2]
            assert wd.GetOutputPort("hold").Eval(wd.GetMyContextFromRoot(root))[0] == 0.0
            assert abs(fz - 6.0) < 0.6, fz  # converged on the compensated force
            assert abs(plant["depth"] - 6.0 / k_spring) < 0.4e-3
            depth_before = plant["depth"]
            srv.pause()
            sim.AdvanceTo(1.8)
            wctx = wd.GetMyContextFromRoot(root)
            assert wd.GetOutputPort("hold").Eval(wctx)[0] == 1.0
            assert 1.1 < wd.trip_time(wctx) < 1.6  # timeout 0.25 s after the pause at 1.0
            assert plant["depth"] < depth_before - 0.005  # retracting
            assert client.counters.rejected == 0 and client.counters.reconnect >= 1
        finally:
            client.close()


def test_lcm_channel_age_system_and_watchdog_trip_on_arm_status():
    lcm = DrakeLcm("memq://")
    clk = Clock()
    mon = LcmChannelMonitor(lcm, "IIWA_STATUS", handle_subscriptions=True, clock=clk)
    b = DiagramBuilder()
    age = b.AddSystem(LcmChannelAgeSystem(mon, rate_hz=100.0))
    wd = b.AddSystem(WatchdogSystem({"arm": 0.05}, startup_grace_s=0.02, rate_hz=100.0))
    b.Connect(age.get_output_port(), wd.GetInputPort("arm_age_s"))
    sim = Simulator(b.Build())
    root = sim.get_mutable_context()
    hold = wd.GetOutputPort("hold")
    lcm.Publish(channel="IIWA_STATUS", buffer=b"\x00")
    for k in range(1, 6):
        clk.t += 0.01
        lcm.Publish(channel="IIWA_STATUS", buffer=b"\x00")
        sim.AdvanceTo(0.01 * k + 0.001)
    assert hold.Eval(wd.GetMyContextFromRoot(root))[0] == 0.0
    clk.t += 0.1  # status stops
    sim.AdvanceTo(0.08)
    wctx = wd.GetMyContextFromRoot(root)
    assert hold.Eval(wctx)[0] == 1.0 and wd.GetOutputPort("stale").Eval(wctx)[0] == 1.0
    lcm.Publish(channel="IIWA_STATUS", buffer=b"\x00")  # it comes back: still latched
    sim.AdvanceTo(0.1)
    assert hold.Eval(wctx)[0] == 1.0 and wd.GetOutputPort("stale").Eval(wctx)[0] == 0.0


def test_watchdog_system_grace_unlatched_and_unconnected():
    wd = WatchdogSystem({"ft": 0.05, "video": 0.5}, startup_grace_s=1.0, latch=False,
                        rate_hz=100.0)
    sim = Simulator(wd)
    ctx = sim.get_mutable_context()
    wd.GetInputPort("ft_age_s").FixValue(ctx, [np.inf])
    wd.GetInputPort("video_age_s").FixValue(ctx, [0.1])
    sim.AdvanceTo(0.5)
    assert wd.GetOutputPort("hold").Eval(ctx)[0] == 0.0  # never seen, in grace
    sim.AdvanceTo(1.5)
    np.testing.assert_array_equal(wd.GetOutputPort("stale").Eval(ctx), [1.0, 0.0])
    assert wd.GetOutputPort("hold").Eval(ctx)[0] == 1.0
    assert wd.trip_time(ctx) == pytest.approx(1.0)  # first update after the grace period
    wd.GetInputPort("ft_age_s").FixValue(ctx, [0.01])
    sim.AdvanceTo(1.6)
    assert wd.GetOutputPort("hold").Eval(ctx)[0] == 0.0 and math.isnan(wd.trip_time(ctx))
    sim2 = Simulator(wd)
    wd.GetInputPort("ft_age_s").FixValue(sim2.get_mutable_context(), [0.0])
    with pytest.raises(RuntimeError, match="video_age_s"):
        sim2.AdvanceTo(0.02)


@pytest.fixture(scope="module")
def small_video(tmp_path_factory):
    path = tmp_path_factory.mktemp("vid") / "us.avi"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (640, 480))
    for i in range(4):
        f = np.zeros((480, 640, 3), np.uint8)
        f[100:400, 200:500] = 40 + 50 * i
        w.write(f)
    w.release()
    return path


def test_video_capture_system_outputs_image_like_the_simulated_probe(small_video):
    src = VideoCaptureSource(str(small_video), CropRect(200, 100, 300, 300), stale_after_s=0.05)
    b = DiagramBuilder()
    vid = b.AddSystem(VideoCaptureSystem(src, rate_hz=10.0))
    sim = Simulator(b.Build())
    ctx = vid.GetMyContextFromRoot(sim.get_mutable_context())
    img = vid.GetOutputPort("image").Eval(ctx)
    assert (img.width(), img.height()) == (224, 224) and np.asarray(img.data).max() == 0
    assert vid.GetOutputPort("stale").Eval(ctx)[0] == 1.0
    sim.AdvanceTo(0.25)  # updates at 0, 0.1, 0.2
    img = np.asarray(vid.GetOutputPort("image").Eval(ctx).data)[:, :, 0]
    assert img.dtype == np.uint8 and abs(img.mean() - (40 + 50 * 2)) < 4
    assert vid.GetOutputPort("frame_index").Eval(ctx)[0] == 3
    assert vid.GetOutputPort("stale").Eval(ctx)[0] == 0.0
    assert vid.GetOutputPort("timestamps").Eval(ctx)[0] == pytest.approx(0.2, abs=1e-3)
    sim.AdvanceTo(0.65)  # the file ends after 4 frames
    assert vid.GetOutputPort("frame_index").Eval(ctx)[0] == 4
    src.close()


def test_hardware_config_yaml_and_factories(small_video, tmp_path):
    text = f"""
ft:
  protocol: lcm
  lcm: {{channel: FT_RAW, lcm_bus: default}}
  R_TS: [[1, 0, 0], [0, -1, 0], [0, 0, -1]]
  sign: -1
video:
  source: "{small_video}"
  crop: [200, 100, 300, 300]
watchdog: {{arm_status_timeout_s: 0.1}}
"""
    cfg = validate_hardware_config(yaml_load_typed(schema=HardwareConfig, data=text))
    assert cfg.watchdog.arm_status_timeout_s == 0.1 and cfg.ft.sign == -1
    lcm = DrakeLcm("memq://")
    src = make_wrench_source(cfg.ft, {"default": lcm}, stale_after_s=0.1)
    assert isinstance(src, LcmForceTorqueSource) and src.channel == "FT_RAW"
    publish_force_torque(lcm, "FT_RAW", [0, 0, 1, 0, 0, 0], 1)
    lcm.HandleSubscriptions(0)
    np.testing.assert_allclose(src.poll().wrench_T, [0, 0, 1, 0, 0, 0])  # (-1) * (-1)
    with make_video_source(cfg.video, stale_after_s=0.5) as v:
        f, stale = v.poll()
        assert v.crop == CropRect(200, 100, 300, 300) and f.image.shape == (224, 224) and not stale
    cfg.ft.protocol = "netft"
    assert isinstance(make_wrench_source(cfg.ft, stale_after_s=0.1), NetFtClient)
    with pytest.raises(HardwareConfigError, match="lcm_bus"):
        cfg.ft.protocol = "lcm"
        make_wrench_source(cfg.ft, {}, stale_after_s=0.1)
    for patch, msg in [
        ("ft: {protocol: can}", "ft.protocol"),
        ("ft: {sign: 2}", "sign"),
        ("video: {crop: [0, 0, 10]}", "video.crop"),
        ("watchdog: {arm_status_timeout_s: 0}", "watchdog.arm_status_timeout_s"),
        ("ft: {R_TS: [[1, 0, 0], [0, 1, 0], [0, 0, -1]]}", "rotation"),
    ]:
        with pytest.raises(HardwareConfigError, match=msg):
            validate_hardware_config(yaml_load_typed(schema=HardwareConfig, data=patch))


def test_sensor_pose_from_joint_positions_feeds_gravity_compensation():
    from drake_us.hardware.systems import SensorPoseFromJointPositions
    from drake_us.station.station import make_arm_plant

    arm = make_arm_plant()
    frame_T = arm.GetJointByName("ft_sensor_weld").frame_on_child()
    q_joints = np.array([0.3, 0.7, -0.2, -1.4, 0.1, 0.9, 0.4])
    pctx = arm.CreateDefaultContext()
    arm.SetPositions(pctx, q_joints)
    R_WT = arm.CalcRelativeTransform(pctx, arm.world_frame(), frame_T).rotation().matrix()

    lcm = DrakeLcm("memq://")
    src = LcmForceTorqueSource(lcm, "FT", clock=Clock())
    b = DiagramBuilder()
    fk = b.AddSystem(SensorPoseFromJointPositions(arm, frame_T))
    ft = b.AddSystem(ForceTorqueSensorSystem(src, CAL, rate_hz=100.0))
    b.Connect(b.AddSystem(ConstantVectorSource(q_joints)).get_output_port(),
              fk.GetInputPort("position"))
    b.Connect(fk.GetOutputPort("pose_WT"), ft.GetInputPort("pose_WT"))
    sim = Simulator(b.Build())
    root = sim.get_mutable_context()
    pose = fk.GetOutputPort("pose_WT").Eval(fk.GetMyContextFromRoot(root))
    from drake_us.geometry import quat_to_matrix

    np.testing.assert_allclose(quat_to_matrix(pose[:4]), R_WT, atol=1e-12)
    # What the sensor reads with the probe in the air in that arm pose: bias + weight.
    g_T = R_WT.T @ np.array([0.0, 0.0, -9.80665])
    weight = -CAL.mass_kg * g_T
    raw = np.concatenate([weight, np.cross(CAL.com_T, weight)]) + np.asarray(CAL.bias)
    publish_force_torque(lcm, "FT", raw, 1)
    sim.AdvanceTo(0.015)
    np.testing.assert_allclose(
        ft.GetOutputPort("wrench_T").Eval(ft.GetMyContextFromRoot(root)), 0.0, atol=1e-9)
