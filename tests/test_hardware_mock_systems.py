"""Device-side mock systems: simulated sensor outputs served over RDT, LCM and MJPEG, read back by
the hardware drivers."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.lcm import DrakeLcm
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantValueSource, ConstantVectorSource
from pydrake.systems.sensors import ImageGrey8U

from drake_us.geometry import quat_from_axis_angle, quat_multiply
from drake_us.hardware.gravity import FtCalibration
from drake_us.hardware.lcm_ft import LcmForceTorqueSource
from drake_us.hardware.mock_systems import (
    LcmForceTorquePublisherSystem,
    MjpegMockSystem,
    NetFtMockSystem,
)
from drake_us.hardware.mounting import SensorMounting
from drake_us.hardware.netft import NetFtClient
from drake_us.hardware.video import CropRect, VideoCaptureSource

Q = quat_multiply(quat_from_axis_angle([1.0, 1.0, 0.0], 0.5), quat_from_axis_angle([1, 0, 0],
                                                                                    math.pi))
POSE = np.concatenate([Q, [0.5, 0.1, 0.4]])
CAL = FtCalibration(bias=(0.2, 0.1, -0.3, 0.004, 0.0, -0.002), mass_kg=0.55,
                    com_T=(0.0, 0.003, 0.065))
MOUNT = SensorMounting(R_TS=((0, -1, 0), (1, 0, 0), (0, 0, 1)), sign=-1)
CONTACT = np.array([0.4, -0.1, 7.5, 0.03, -0.01, 0.002])


def _wrench_diagram(sink):
    b = DiagramBuilder()
    sys = b.AddSystem(sink)
    b.Connect(b.AddSystem(ConstantVectorSource(CONTACT)).get_output_port(),
              sys.GetInputPort("wrench_T"))
    b.Connect(b.AddSystem(ConstantVectorSource(POSE)).get_output_port(),
              sys.GetInputPort("pose_WT"))
    return Simulator(b.Build())


def test_netft_mock_system_serves_raw_reading_that_compensates_back():
    mock = NetFtMockSystem(CAL, MOUNT, update_rate_hz=100.0, rdt_rate_hz=500.0)
    try:
        sim = _wrench_diagram(mock)
        sim.AdvanceTo(0.05)
        with NetFtClient(*mock.address, mounting=MOUNT) as client:
            t_end = time.monotonic() + 2.0
            s = None
            while time.monotonic() < t_end and (s is None or s.sequence < 5):
                s = client.poll()
                time.sleep(0.005)
            assert s is not None and not s.stale
            # 1e-6 N per count: the round trip is exact to the counts resolution
            np.testing.assert_allclose(CAL.compensate(s.wrench_T, Q), CONTACT, atol=2e-6)
            assert abs(s.wrench_T[2] - CONTACT[2]) > 1.0  # the raw reading does carry the load
    finally:
        mock.close()


def test_lcm_publisher_system_round_trip():
    lcm = DrakeLcm("memq://")
    src = LcmForceTorqueSource(lcm, "FT", mounting=MOUNT)
    sim = _wrench_diagram(LcmForceTorquePublisherSystem(lcm, "FT", CAL, MOUNT, rate_hz=100.0))
    sim.AdvanceTo(0.025)
    s = src.poll()
    assert s.sequence == 20  # ms of the third publish at t = 0.02
    np.testing.assert_allclose(CAL.compensate(s.wrench_T, Q), CONTACT, atol=1e-12)
    assert src.counters["accepted"] == 3


def test_mock_without_pose_needs_it_when_the_probe_has_mass():
    lcm = DrakeLcm("memq://")
    b = DiagramBuilder()
    pub = b.AddSystem(LcmForceTorquePublisherSystem(lcm, "FT", CAL, rate_hz=100.0))
    b.Connect(b.AddSystem(ConstantVectorSource(CONTACT)).get_output_port(),
              pub.GetInputPort("wrench_T"))
    with pytest.raises(RuntimeError, match="pose_WT"):
        Simulator(b.Build()).AdvanceTo(0.01)


def test_mjpeg_mock_system_frames_are_read_back_by_the_capture():
    yy, xx = np.mgrid[0:224, 0:224]
    pattern = ((xx // 28 + yy // 28) % 2 * 150 + 50).astype(np.uint8)  # 8x8 checkerboard
    img = ImageGrey8U(224, 224)
    img.mutable_data[:, :, 0] = pattern
    crop = CropRect(500, 150, 896, 784)
    b = DiagramBuilder()
    mock = b.AddSystem(MjpegMockSystem(crop, fps=25.0, update_rate_hz=10.0))
    b.Connect(b.AddSystem(ConstantValueSource(AbstractValue.Make(img))).get_output_port(),
              mock.GetInputPort("image"))
    sim = Simulator(b.Build())
    try:
        sim.AdvanceTo(0.01)
        with VideoCaptureSource(mock.url, crop, read_timeout_s=1.0) as src:
            t_end = time.monotonic() + 4.0
            f = None
            while time.monotonic() < t_end and (f is None or f.index < 3):
                f, stale = src.poll()
                time.sleep(0.01)
            assert f is not None and f.index >= 3 and src.frame_size == (1920, 1080)
            err = np.abs(f.image.astype(int) - pattern.astype(int))
            assert err.mean() < 6, err.mean()
    finally:
        mock.close()


def test_add_hardware_sensors_against_the_mock_devices(tmp_path):
    """Device side (mock F/T over RDT, mock scanner over MJPEG, arm status over LCM) and the
    hardware side built from a YAML configuration, in one process over loopback."""
    from pydrake.common.yaml import yaml_load_typed

    from drake_us.hardware.config import HardwareConfig
    from drake_us.hardware.systems import AddHardwareSensors

    yy, xx = np.mgrid[0:224, 0:224]
    pattern = (xx + yy).astype(np.uint8)
    img = ImageGrey8U(224, 224)
    img.mutable_data[:, :, 0] = pattern
    crop = CropRect(600, 200, 720, 640)
    dev = DiagramBuilder()
    ft_mock = dev.AddSystem(NetFtMockSystem(CAL, MOUNT, update_rate_hz=100.0, rdt_rate_hz=500.0))
    video_mock = dev.AddSystem(MjpegMockSystem(crop, fps=25.0))
    dev.Connect(dev.AddSystem(ConstantVectorSource(CONTACT)).get_output_port(),
                ft_mock.GetInputPort("wrench_T"))
    dev.Connect(dev.AddSystem(ConstantVectorSource(POSE)).get_output_port(),
                ft_mock.GetInputPort("pose_WT"))
    dev.Connect(dev.AddSystem(ConstantValueSource(AbstractValue.Make(img))).get_output_port(),
                video_mock.GetInputPort("image"))
    Simulator(dev.Build()).AdvanceTo(0.02)  # servers now stream the latest values on their own
    CAL.save(tmp_path / "ft.json")
    host, port = ft_mock.address
    hw = yaml_load_typed(schema=HardwareConfig, data=f"""
ft:
  netft: {{host: {host}, port: {port}}}
  R_TS: {[list(r) for r in MOUNT.R_TS]}
  sign: {MOUNT.sign}
  calibration_path: ft.json
video: {{source: "{video_mock.url}", crop: [600, 200, 720, 640]}}
watchdog: {{arm_status_timeout_s: 0.3, startup_grace_s: 0.5}}
""")
    lcm = DrakeLcm("memq://")
    b = DiagramBuilder()
    hs = AddHardwareSensors(b, hw, {"default": lcm}, arm_status=(lcm, "IIWA_STATUS"),
                            pump_lcm=True, base_dir=tmp_path, ft_timeout_s=0.3,
                            video_timeout_s=1.0)
    try:
        b.Connect(b.AddSystem(ConstantVectorSource(POSE)).get_output_port(),
                  hs.ft.GetInputPort("pose_WT"))
        sim = Simulator(b.Build())
        sim.set_target_realtime_rate(1.0)
        root = sim.get_mutable_context()
        t = 0.0
        while t < 0.8:
            lcm.Publish(channel="IIWA_STATUS", buffer=b"\x00")
            t += 0.02
            sim.AdvanceTo(t)
        ctx = {s: s.GetMyContextFromRoot(root) for s in (hs.ft, hs.video, hs.watchdog)}
        np.testing.assert_allclose(hs.ft.GetOutputPort("wrench_T").Eval(ctx[hs.ft]), CONTACT,
                                   atol=1e-5)
        image = np.asarray(hs.video.GetOutputPort("image").Eval(ctx[hs.video]).data)[:, :, 0]
        assert np.abs(image.astype(int) - pattern.astype(int)).mean() < 6
        assert hs.watchdog.GetOutputPort("hold").Eval(ctx[hs.watchdog])[0] == 0.0
        assert hs.watchdog.stream_names == ["ft", "video", "arm"]
        ft_mock.server.pause()
        while t < 1.4:
            lcm.Publish(channel="IIWA_STATUS", buffer=b"\x00")
            t += 0.02
            sim.AdvanceTo(t)
        assert hs.watchdog.GetOutputPort("hold").Eval(ctx[hs.watchdog])[0] == 1.0
        np.testing.assert_array_equal(
            hs.watchdog.GetOutputPort("stale").Eval(ctx[hs.watchdog]), [1.0, 0.0, 0.0])
    finally:
        ft_mock.close()
        video_mock.close()
        hs.ft.source.close()
        hs.video.source.close()
