"""The mock hardware: the SIMULATED scan station behind the real protocols, on loopback.

``BuildMockHardware(scenario)`` wraps ``MakeScanStation(scenario, hardware=False)`` with the
device side of every driver the hardware station (``drake_us.station.hardware``) talks to, at the
addresses in the scenario's ``hardware:`` section:

- arm: Drake's ``LcmSubscriberSystem`` (``lcmt_iiwa_command`` on ``hardware.arm.command_channel``,
  validated and relayed by ``LcmValidatingRelay``)
  → ``IiwaCommandReceiver`` → the station's ``iiwa.position`` / ``iiwa.feedforward_torque``; the
  station's ``iiwa.*`` outputs → ``IiwaStatusSender`` → ``LcmPublisherSystem``
  (``lcmt_iiwa_status`` on ``hardware.arm.status_channel`` every 5 ms, Drake's iiwa status
  period), on the bus ``iiwa_driver.lcm_bus`` (``udpm://…?ttl=0`` between processes).
- F/T: ``NetFtMockSystem`` (server in a child process, ``ProcessNetFtServer``) serves the
  station's ``ft.wrench_T`` plus what the real sensor also
  reads (the bias and the probe's gravity load of ``calibration``, at the simulated sensor pose),
  in the sensor's own axes (``hardware.ft.R_TS``, ``sign``), as ATI Net F/T RDT over UDP at
  ``hardware.ft.netft.host:port`` with its counts per force/torque.
- video: ``MjpegMockSystem`` draws the station's ``ultrasound.image`` into the crop rectangle
  ``hardware.video.crop`` of a 1920×1080 scanner screen and serves it as MJPEG over HTTP at the
  ``http://127.0.0.1:PORT/...`` of ``hardware.video.source``.

Only loopback addresses are served. ``sims/mock_hardware.py`` is the command line.
"""

from __future__ import annotations

import ipaddress
import urllib.parse
from dataclasses import dataclass

from drake import lcmt_iiwa_command, lcmt_iiwa_status
from pydrake.manipulation import IiwaCommandReceiver, IiwaStatusSender, ParseIiwaControlMode
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.lcm import LcmPublisherSystem, LcmSubscriberSystem

from drake_us.hardware.config import HardwareConfigError, make_mounting
from drake_us.hardware.gravity import FtCalibration
from drake_us.hardware.lcm_relay import LcmValidatingRelay, check_iiwa_command
from drake_us.hardware.mock_systems import MjpegMockSystem, NetFtMockSystem
from drake_us.hardware.netft import CountsScale, NetworkFaults
from drake_us.hardware.netft_process import ProcessNetFtServer
from drake_us.hardware.network import NetworkError, check_station_lcm
from drake_us.hardware.video import CropRect
from drake_us.station.hardware import add_lcm_buses
from drake_us.station.station import MakeScanStation
from drake_us.systems.frame_pose import RelativeFramePose


class MockHardwareError(ValueError):
    """The scenario cannot be served by the mock; the message names the key."""


def _loopback(host: str, key: str) -> str:
    try:
        ok = host == "localhost" or ipaddress.ip_address(host).is_loopback
    except ValueError:
        ok = False
    if not ok:
        raise MockHardwareError(f"{key}: the mock serves loopback only (127.0.0.1), got {host!r}")
    return "127.0.0.1" if host == "localhost" else host


def video_server_address(source: str) -> tuple[str, int]:
    """(host, port) of an ``http://127.0.0.1:PORT/...`` video source (the mock's MJPEG server)."""
    u = urllib.parse.urlparse(source)
    if u.scheme != "http" or u.port is None:
        raise MockHardwareError(
            f"hardware.video.source: the mock serves MJPEG at http://127.0.0.1:PORT/stream.mjpg, "
            f"got {source!r}"
        )
    return _loopback(u.hostname or "", "hardware.video.source"), int(u.port)


@dataclass
class MockHardware:
    """What ``BuildMockHardware`` built."""

    diagram: object
    station: object
    netft: object
    mjpeg: object
    lcm_url: str
    #: validates IIWA_COMMAND (malformed commands are counted, never a crash)
    command_relay: object = None

    def close(self) -> None:
        self.netft.close()
        self.mjpeg.close()


def BuildMockHardware(scenario, *, calibration: FtCalibration | None = None, patient=None,
                      renderer=None, ft_process: bool = True,
                      network: NetworkFaults | None = None) -> MockHardware:
    """The simulated station wrapped in the device-side protocols (module docstring).

    Args:
      scenario: a scenario with a ``hardware:`` section (its simulation fields configure the
        simulated station, its ``hardware:`` fields the addresses and the sensor's axes).
      calibration: the mock sensor's bias and probe inertia (added to the contact wrench);
        None: the reading is the contact wrench itself.
      patient, renderer: passed to ``MakeScanStation``.
      ft_process: serve the Net F/T from a child process (``ProcessNetFtServer``); False: from a
        thread of this process (``MockNetFtServer``).
      network: faults of the Net F/T link (``NetworkFaults``: seeded record loss, duplicates,
        reordering); stalls: ``mock.netft.server.stall(seconds)``.
    """


    hw = scenario.hardware
    if hw is None:
        raise MockHardwareError("the scenario has no 'hardware:' section (systems/hardware.yaml)")
    if hw.ft.protocol != "netft":
        raise MockHardwareError(
            f"hardware.ft.protocol: the mock serves 'netft', got {hw.ft.protocol!r}"
        )
    ft_host = _loopback(hw.ft.netft.host, "hardware.ft.netft.host")
    video_host, video_port = video_server_address(hw.video.source)
    if not hw.video.crop:
        raise MockHardwareError("hardware.video.crop: the mock draws the image into a crop "
                                "rectangle of its screen; give [x, y, w, h]")
    try:
        mounting = make_mounting(hw.ft)
    except (ValueError, HardwareConfigError) as e:
        raise MockHardwareError(f"hardware.ft: {e}") from None
    drv = scenario.iiwa_driver
    mode = ParseIiwaControlMode(drv.control_mode)
    try:  # the arm's bus: ttl=0, and a warning (or refusal) unless routed through loopback
        check_station_lcm(scenario)
    except NetworkError as e:
        raise MockHardwareError(str(e)) from None

    builder = DiagramBuilder()
    buses = add_lcm_buses(builder, scenario.lcm_buses)
    if drv.lcm_bus not in buses:
        raise MockHardwareError(f"iiwa_driver.lcm_bus: no bus {drv.lcm_bus!r} in lcm_buses")
    lcm = buses[drv.lcm_bus]
    station = builder.AddNamedSystem("station", MakeScanStation(
        scenario, None, patient=patient, renderer=renderer, hardware=False))
    plant = station.GetSubsystemByName("plant")

    relay = LcmValidatingRelay(lcm, hw.arm.command_channel, lcmt_iiwa_command,
                               check_iiwa_command)
    sub = builder.AddNamedSystem("iiwa_command_subscriber", LcmSubscriberSystem.Make(
        relay.relayed_channel, lcmt_iiwa_command, lcm, use_cpp_serializer=True))
    rx = builder.AddNamedSystem("iiwa_command_receiver", IiwaCommandReceiver(7, mode))
    builder.Connect(sub.get_output_port(), rx.GetInputPort("lcmt_iiwa_command"))
    builder.Connect(station.GetOutputPort("iiwa.position_measured"),
                    rx.GetInputPort("position_measured"))
    builder.Connect(rx.GetOutputPort("position"), station.GetInputPort("iiwa.position"))
    if station.HasInputPort("iiwa.feedforward_torque"):
        builder.Connect(rx.GetOutputPort("torque"),
                        station.GetInputPort("iiwa.feedforward_torque"))
    tx = builder.AddNamedSystem("iiwa_status_sender", IiwaStatusSender(7))
    for name in ("position_commanded", "position_measured", "velocity_estimated",
                 "torque_commanded", "torque_measured", "torque_external"):
        builder.Connect(station.GetOutputPort(f"iiwa.{name}"), tx.GetInputPort(name))
    pub = builder.AddNamedSystem("iiwa_status_publisher", LcmPublisherSystem.Make(
        hw.arm.status_channel, lcmt_iiwa_status, lcm, publish_period=0.005,
        use_cpp_serializer=True))
    builder.Connect(tx.get_output_port(), pub.get_input_port())

    n = hw.ft.netft
    scale = CountsScale(n.counts_per_force, n.counts_per_torque)
    # The sensor streams from its own process (as the real one from its own hardware): an
    # in-process thread would share the interpreter with the simulation and stream in bursts.
    server = ProcessNetFtServer(scale, host=ft_host, port=n.port, network=network) \
        if ft_process else None
    netft = builder.AddNamedSystem("netft_mock", NetFtMockSystem(
        calibration, mounting, scale, host=ft_host, port=n.port,
        update_rate_hz=scenario.ft_sensor.rate_hz, server=server, network=network))
    sensor_pose = builder.AddNamedSystem("sensor_pose", RelativeFramePose(
        plant, plant.world_frame(), plant.GetJointByName("ft_sensor_weld").frame_on_child()))
    builder.Connect(station.GetOutputPort("plant.body_poses"),
                    sensor_pose.GetInputPort("body_poses"))
    builder.Connect(station.GetOutputPort("ft.wrench_T"), netft.GetInputPort("wrench_T"))
    builder.Connect(sensor_pose.GetOutputPort("pose"), netft.GetInputPort("pose_WT"))

    mjpeg = builder.AddNamedSystem("mjpeg_mock", MjpegMockSystem(
        CropRect.from_sequence(hw.video.crop), fps=max(15.0, 1.5 * hw.video.rate_hz),
        update_rate_hz=scenario.probe.image_rate_hz, host=video_host, port=video_port))
    builder.Connect(station.GetOutputPort("ultrasound.image"), mjpeg.GetInputPort("image"))
    diagram = builder.Build()
    diagram.set_name("mock_hardware")
    return MockHardware(diagram, station, netft, mjpeg,
                        scenario.lcm_buses[drv.lcm_bus].lcm_url, relay)
