"""Closed loop over loopback: the hardware station (this process) against sims/mock_hardware.py
(a subprocess running the simulated station behind LCM iiwa on udpm://...?ttl=0, a Net F/T RDT
server and an MJPEG stream), then the watchdog firing and the station retracting when the mock's
F/T sensor goes silent. The mock is started with a timeout and always killed."""

from __future__ import annotations

import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from drake_us.hardware.gravity import FtCalibration
from drake_us.station import MakeScanStation, load_scenario, make_arm_plant
from drake_us.station.press import NormalForceAdmittance
from drake_us.station.station import station_start_positions
from drake_us.systems.scan import station_scan_frame

REPO = Path(__file__).resolve().parents[1]
MOCK = REPO / "sims" / "mock_hardware.py"
CAL = FtCalibration(bias=(0.3, -0.2, 0.5, 0.01, -0.004, 0.002), mass_kg=0.42,
                    com_T=(0.002, -0.001, 0.07))
FORCE_N = 6.0


def _free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _scenario_text(cal_path: Path) -> str:
    group = 239, 255, 76, 20 + os.getpid() % 200
    lcm = f"udpm://{'.'.join(map(str, group))}:{_free_port(socket.SOCK_DGRAM)}?ttl=0"
    return f"""
patient: {{breathing: {{enabled: false}}}}
lcm_buses: {{iiwa: {{lcm_url: '{lcm}'}}}}
hardware:
  ft: {{netft: {{port: {_free_port(socket.SOCK_DGRAM)}}}, calibration_path: '{cal_path}'}}
  video: {{source: 'http://127.0.0.1:{_free_port(socket.SOCK_STREAM)}/stream.mjpg'}}
  watchdog: {{arm_status_timeout_s: 1.0, startup_grace_s: 3.0}}
  arm: {{wait_for_status_s: 30.0, retract_distance_m: 0.05, retract_duration_s: 1.5}}
controller: {{supervisor: {{ft_timeout: 1.0, image_timeout: 2.0}}}}
"""


class _Mock:
    """sims/mock_hardware.py as a subprocess; lines of its output in a queue."""

    def __init__(self, text: str, timeout_s: float = 120.0):
        self.proc = subprocess.Popen(
            [sys.executable, str(MOCK), "--scenario", "hardware", "--scenario_text", text,
             "--duration", str(timeout_s), "--quiet"],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=REPO,
            start_new_session=True,
        )
        self.lines: queue.Queue[str] = queue.Queue()
        self.log: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.put(line)

    def wait_for(self, needle: str, timeout_s: float) -> str:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            try:
                line = self.lines.get(timeout=0.2)
            except queue.Empty:
                if self.proc.poll() is not None:
                    break
                continue
            self.log.append(line)
            if needle in line:
                return line
        raise AssertionError(f"mock_hardware: no {needle!r} within {timeout_s} s; "
                             f"rc={self.proc.poll()}; output: {''.join(self.log)[-2000:]}")

    def kill(self) -> None:
        """SIGTERM to the whole process group (as ``timeout`` or a shell's Ctrl-C do), then
        SIGKILL if it has not ended in 10 s."""
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(timeout=10)


def _press_diagram(scenario):
    b = DiagramBuilder()
    station = b.AddSystem(MakeScanStation(scenario))
    station.set_name("station")
    ctl = b.AddSystem(NormalForceAdmittance(
        make_arm_plant(), station_scan_frame(station), station_start_positions(station), FORCE_N,
        3000.0, period_s=0.01))
    b.Connect(station.GetOutputPort("ft.wrench_T"), ctl.GetInputPort("wrench_T"))
    b.Connect(ctl.GetOutputPort("iiwa_position"), station.GetInputPort("iiwa.position"))
    b.Connect(b.AddSystem(ConstantVectorSource(np.zeros(7))).get_output_port(),
              station.GetInputPort("iiwa.feedforward_torque"))
    return b.Build(), station


def test_closed_loop_against_mock_hardware_then_watchdog_retracts(tmp_path):
    cal_path = tmp_path / "ft_calibration.json"
    CAL.save(cal_path)
    text = _scenario_text(cal_path)
    ft_port = load_scenario("hardware", scenario_text=text).hardware.ft.netft.port
    mock = _Mock(text)
    try:
        mock.wait_for("mock_hardware: ready", 120.0)
        scenario = load_scenario("hardware", scenario_text=text)
        diagram, station = _press_diagram(scenario)
        sim = Simulator(diagram)
        sim.Initialize()  # waits for the first IIWA_STATUS, F/T reading and video frame
        ctx = station.GetMyContextFromRoot(sim.get_context())

        def out(name):
            return np.array(station.GetOutputPort(name).Eval(ctx), copy=True)

        # Initialization waited for every stream: controllers never see "nothing received".
        assert np.isfinite(out("ft.age_s")[0]) and out("ultrasound.frame_index")[0] >= 1
        fz, load_err, frames = [], [], []
        for t in np.arange(0.1, 5.0001, 0.1):
            sim.AdvanceTo(t)
            if t > 3.95:
                w, raw = out("ft.wrench_T"), out("ft.wrench_T_raw")
                fz.append(w[2])
                pose_WT = station.GetSubsystemByName("sensor_pose").GetOutputPort("pose").Eval(
                    station.GetSubsystemByName("sensor_pose").GetMyContextFromRoot(
                        sim.get_context()))
                load_err.append(raw - w - CAL.load_wrench(pose_WT[:4]))
                frames.append(out("ultrasound.frame_index")[0])
        assert out("watchdog.hold")[0] == 0.0, (out("watchdog.tripped_by"), mock.log)
        # Malformed arm messages on the bus, both ways: rejected and counted, never a crash.
        from pydrake.lcm import DrakeLcm

        from drake_us.station.hardware import arm_status_counters

        bus = DrakeLcm(scenario.lcm_buses["iiwa"].lcm_url)
        # (Counting by reason is tested over memq in test_hardware_station.py; across processes
        # UDP multicast delivery of the junk is best effort, so here: survive it, both sides.)
        for _ in range(5):
            for junk in (b"\x00", b"\x01garbage" * 3):
                bus.Publish(channel="IIWA_STATUS", buffer=junk)
                bus.Publish(channel="IIWA_COMMAND", buffer=junk)
            sim.AdvanceTo(sim.get_context().get_time() + 0.1)
        counters = arm_status_counters(station)
        assert counters["accepted"] > 0, counters
        assert mock.proc.poll() is None and out("watchdog.hold")[0] == 0.0
        # The admittance loop closed over LCM + RDT holds the commanded force (breathing off).
        assert abs(np.mean(fz) - FORCE_N) < 1.5, fz
        # The mock adds bias and the probe's weight; the station's compensation removes them.
        # (Up to the arm's motion between the F/T update and this sample.)
        assert np.abs(load_err).max() < 1e-3
        raw_minus_comp = raw - w  # probe vertical: fz carries -m g plus the bias
        assert raw_minus_comp[2] == pytest.approx(CAL.bias[2] - CAL.mass_kg * 9.80665, abs=0.02)
        assert frames[-1] > frames[0] > 5  # the video arrives at about 10 Hz
        image = np.asarray(station.GetOutputPort("ultrasound.image").Eval(ctx).data)
        assert image.shape == (224, 224, 1) and image.mean() > 5  # the simulated B-mode image
        z_before = out("probe.pose_S")[6]
        assert z_before > 0.0  # pressed into the body (S z is inward)

        os.kill(mock.proc.pid, signal.SIGUSR1)  # the F/T sensor goes silent
        mock.wait_for("F/T paused", 10.0)
        t_stop = sim.get_context().get_time()
        t_trip = None
        for t in np.arange(t_stop + 0.1, t_stop + 5.0001, 0.1):
            sim.AdvanceTo(t)
            if t_trip is None and out("watchdog.hold")[0] > 0.5:
                t_trip = t
        assert t_trip is not None and t_trip - t_stop < 3.0
        names = station.GetSubsystemByName("watchdog").stream_names
        stale = dict(zip(names, out("watchdog.stale")))
        assert stale == {"ft": 1.0, "video": 0.0, "arm": 0.0}
        assert dict(zip(names, out("watchdog.tripped_by"))) == stale
        assert out("iiwa.guard")[0] == 1.0 and out("ft.stale")[0] == 1.0
        # Held and retracted 5 cm out of the body, measured by the mock's arm.
        assert out("probe.pose_S")[6] < z_before - 0.04
    finally:
        mock.kill()
    # A TERM to the process group ends the mock cleanly, its F/T server process included.
    assert mock.proc.returncode == 0
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", ft_port))


def test_mock_refuses_non_loopback_addresses():
    r = subprocess.run(
        [sys.executable, str(MOCK), "--set", "hardware.ft.netft.host=10.1.2.3"],
        capture_output=True, text=True, timeout=120, cwd=REPO,
    )
    assert r.returncode == 2
    assert "hardware.ft.netft.host" in r.stderr and "loopback" in r.stderr


@pytest.mark.parametrize("flag", ["--duration=abc"])
def test_mock_bad_arguments_exit_2(flag):
    r = subprocess.run([sys.executable, str(MOCK), flag], capture_output=True, text=True,
                       timeout=60, cwd=REPO)
    assert r.returncode == 2 and "mock_hardware.py" in r.stderr
