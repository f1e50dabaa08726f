"""Scenario configuration of the hardware drivers (F/T, video, watchdog) and factories.

Typed dataclasses for pydrake's ``yaml_load_typed`` (the ``drake_us.station.scenario`` pattern), so
``systems/hardware.yaml`` can hold, e.g.::

    hardware:
      ft:
        protocol: netft            # or: lcm
        netft: {host: 192.168.1.1, local_host: 192.168.1.100,
                counts_per_force: 1000000, counts_per_torque: 1000000}
        calibration_path: ft_calibration.json
      video:
        source: "0"                # device index, file or stream URL
        crop: [600, 200, 720, 640] # x, y, w, h on the scanner's screen (px)
      watchdog: {arm_status_timeout_s: 0.05}

This module deliberately does not use ``from __future__ import annotations``: pydrake's loader
reads the dataclass field types.
"""

import dataclasses as dc
import math
import typing
from pathlib import Path

from drake_us.hardware.gravity import FtCalibration
from drake_us.hardware.lcm_ft import LcmForceTorqueSource
from drake_us.hardware.mounting import SensorMounting
from drake_us.hardware.netft import CountsScale, NetFtClient
from drake_us.hardware.network import LCM_SCOPES, local_address_towards
from drake_us.hardware.video import CropRect, VideoCaptureSource


class HardwareConfigError(ValueError):
    """A hardware configuration value is out of range; the message names the key."""


def _identity() -> list[list[float]]:
    return [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]


@dc.dataclass
class NetFtDriverConfig:
    """ATI Net F/T over UDP (RDT). Counts per unit from the sensor's configuration page / XML."""

    host: str = "192.168.1.1"
    port: int = 49152
    counts_per_force: float = 1000000.0
    counts_per_torque: float = 1000000.0
    #: Re-send the start request after this long without a record (s).
    restart_after_s: float = 0.25
    #: Local UDP port to bind (0: any free port).
    local_port: int = 0
    #: Local address to bind: that of the interface wired to the sensor (e.g. 192.168.1.100);
    #: empty: the address of the interface the kernel routes to ``host`` (127.0.0.1 for the
    #: mock). Never the wildcard 0.0.0.0 (docs/hardware.md, Network setup).
    local_host: str = ""


@dc.dataclass
class LcmFtDriverConfig:
    """``lcmt_force_torque`` messages on an LCM channel of one of the scenario's buses."""

    channel: str = "FT_SENSOR"
    lcm_bus: str = "default"


@dc.dataclass
class FtDriverConfig:
    """The F/T sensor driver: protocol, mounting into T, gravity calibration, rates."""

    protocol: str = "netft"
    netft: NetFtDriverConfig = dc.field(default_factory=NetFtDriverConfig)
    lcm: LcmFtDriverConfig = dc.field(default_factory=LcmFtDriverConfig)
    #: Rotation from the sensor's own axes to T, and the sign mapping its reading to the wrench
    #: the probe applies to the patient (see drake_us.hardware.mounting).
    R_TS: list[list[float]] = dc.field(default_factory=_identity)
    sign: float = 1.0
    #: Calibration JSON written by ``drake-us ft-calibrate``; empty: no gravity compensation.
    calibration_path: str = ""
    #: How often the Drake system polls the driver (Hz). A reading counts as stale after the
    #: scenario's ``controller.supervisor.ft_timeout`` (the one home of that limit).
    poll_rate_hz: float = 500.0


@dc.dataclass
class VideoCaptureConfig:
    """The scanner's video output."""

    #: Device index ("0"), file path or stream URL.
    source: str = "0"
    #: [x, y, w, h] of the ultrasound image on the screen (px); empty: the whole frame.
    crop: list[int] = dc.field(default_factory=list)
    #: Image rate of the Drake system (Hz): 10 Hz, the data set's rate. A frame counts as stale
    #: after the scenario's ``controller.supervisor.image_timeout``.
    rate_hz: float = 10.0
    #: For files: start again at the end.
    loop: bool = False
    reconnect_after_s: float = 1.0


@dc.dataclass
class WatchdogConfig:
    """Stale-stream thresholds (s); any stale stream -> hold and retract.

    The F/T and video thresholds are the scenario's ``controller.supervisor.ft_timeout`` and
    ``image_timeout`` (one home for each limit); the arm status's is here.
    """

    arm_status_timeout_s: float = 0.05
    startup_grace_s: float = 2.0
    latch: bool = True
    rate_hz: float = 100.0


@dc.dataclass
class ArmLcmConfig:
    """The arm over LCM (Drake's iiwa driver messages) on the scenario's ``iiwa_driver.lcm_bus``,
    and the hardware station's own reaction to a tripped watchdog."""

    status_channel: str = "IIWA_STATUS"
    command_channel: str = "IIWA_COMMAND"
    #: Command publish period (s); Drake's iiwa LCM status period is 0.005 s.
    command_period_s: float = 0.005
    #: Initialization waits this long (wall-clock s) for the first arm status, F/T reading and
    #: video frame, then fails naming the stream.
    wait_for_status_s: float = 10.0
    #: On a trip: hold, then move the probe this far back along -z_P (out of the body) (m) ...
    retract_distance_m: float = 0.05
    #: ... over this long (s), with a smooth (zero-velocity ends) profile.
    retract_duration_s: float = 2.0


@dc.dataclass
class HardwareConfig:
    """All hardware drivers of the station."""

    ft: FtDriverConfig = dc.field(default_factory=FtDriverConfig)
    video: VideoCaptureConfig = dc.field(default_factory=VideoCaptureConfig)
    watchdog: WatchdogConfig = dc.field(default_factory=WatchdogConfig)
    arm: ArmLcmConfig = dc.field(default_factory=ArmLcmConfig)
    #: Pose of the scan frame S in the world (robot base) as (w, x, y, z, px, py, pz), registered
    #: on the real patient; empty: the simulated volunteer's scan site (as ``MakeScanStation``).
    scan_frame_W: list[float] = dc.field(default_factory=list)
    #: Where the arm's LCM multicast may reach (drake_us.hardware.network): "host" (default:
    #: ttl=0, and a warning at start-up when the group is not routed through loopback),
    #: "loopback" (ttl=0 and the loopback route required, else the station refuses to start),
    #: "network" (a remote iiwa driver: ttl > 0 allowed, no checks).
    lcm_scope: str = "host"


def _positive(value: float, key: str) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise HardwareConfigError(f"{key}: must be a positive number, got {value!r}")


def validate_hardware_config(c: HardwareConfig, where: str = "hardware") -> HardwareConfig:
    """Checks values; raises ``HardwareConfigError`` naming ``where`` and the key. Returns ``c``."""
    ft = c.ft
    if ft.protocol not in ("netft", "lcm"):
        raise HardwareConfigError(f"{where}.ft.protocol: 'netft' or 'lcm', got {ft.protocol!r}")
    for key in ("counts_per_force", "counts_per_torque", "restart_after_s"):
        _positive(getattr(ft.netft, key), f"{where}.ft.netft.{key}")
    if not 0 < ft.netft.port < 65536 or not 0 <= ft.netft.local_port < 65536:
        raise HardwareConfigError(f"{where}.ft.netft: port/local_port outside 0..65535")
    if ft.netft.local_host.strip() in ("0.0.0.0", "*", "::"):
        raise HardwareConfigError(
            f"{where}.ft.netft.local_host: {ft.netft.local_host!r} binds every interface; give "
            "the address of the interface wired to the sensor, or leave it empty (the route's)"
        )
    if not ft.netft.host.strip() or ft.netft.host.strip() in ("0.0.0.0", "255.255.255.255"):
        raise HardwareConfigError(f"{where}.ft.netft.host: the sensor's address, got "
                                  f"{ft.netft.host!r}")
    _positive(ft.poll_rate_hz, f"{where}.ft.poll_rate_hz")
    try:
        make_mounting(ft)
    except ValueError as e:
        raise HardwareConfigError(f"{where}.ft: {e}") from None
    v = c.video
    if v.crop and (len(v.crop) != 4 or v.crop[2] <= 0 or v.crop[3] <= 0 or min(v.crop[:2]) < 0):
        raise HardwareConfigError(
            f"{where}.video.crop: [x, y, w, h] with x, y >= 0 and w, h > 0, got {v.crop}"
        )
    for key in ("rate_hz", "reconnect_after_s"):
        _positive(getattr(v, key), f"{where}.video.{key}")
    w = c.watchdog
    for key in ("arm_status_timeout_s", "rate_hz"):
        _positive(getattr(w, key), f"{where}.watchdog.{key}")
    if not w.startup_grace_s >= 0:
        raise HardwareConfigError(f"{where}.watchdog.startup_grace_s: must be >= 0")
    a = c.arm
    for key in ("status_channel", "command_channel"):
        if not getattr(a, key):
            raise HardwareConfigError(f"{where}.arm.{key}: must be a channel name")
    for key in ("command_period_s", "wait_for_status_s", "retract_duration_s"):
        _positive(getattr(a, key), f"{where}.arm.{key}")
    if not (math.isfinite(a.retract_distance_m) and 0 <= a.retract_distance_m <= 0.3):
        raise HardwareConfigError(
            f"{where}.arm.retract_distance_m: must be in [0, 0.3] m, got {a.retract_distance_m}"
        )
    if c.lcm_scope not in LCM_SCOPES:
        raise HardwareConfigError(
            f"{where}.lcm_scope: one of {', '.join(LCM_SCOPES)}, got {c.lcm_scope!r}")
    X = c.scan_frame_W
    if X:
        if len(X) != 7 or not all(isinstance(v, (int, float)) and math.isfinite(v) for v in X):
            raise HardwareConfigError(
                f"{where}.scan_frame_W: expected 7 finite numbers (w, x, y, z, px, py, pz), got {X}"
            )
        if abs(math.sqrt(sum(v * v for v in X[:4])) - 1.0) > 1e-3:
            raise HardwareConfigError(f"{where}.scan_frame_W: the quaternion must be unit norm")
    return c


def make_mounting(ft: FtDriverConfig) -> SensorMounting:
    return SensorMounting(R_TS=tuple(tuple(r) for r in ft.R_TS), sign=ft.sign)


def load_calibration(
    ft: FtDriverConfig, base_dir: str | Path | None = None
) -> FtCalibration | None:
    """The gravity calibration named by ``calibration_path`` (relative to ``base_dir``), or None."""
    if not ft.calibration_path:
        return None
    p = Path(ft.calibration_path)
    if not p.is_absolute() and base_dir is not None:
        p = Path(base_dir) / p
    return FtCalibration.load(p)


def netft_local_host(n: NetFtDriverConfig) -> str:
    """The local address the Net F/T client binds: ``local_host``, or the address of the
    interface the kernel routes to the sensor. Raises ``HardwareConfigError`` if there is none."""
    if n.local_host.strip():
        return n.local_host.strip()
    try:
        return local_address_towards(n.host, n.port)
    except ValueError as e:
        raise HardwareConfigError(f"ft.netft.host: {e}") from None


def make_wrench_source(ft: FtDriverConfig, lcm_buses: typing.Mapping[str, object] | None = None,
                       *, stale_after_s: float):
    """A ``NetFtClient`` or ``LcmForceTorqueSource`` (not yet started) for the configuration.

    ``lcm_buses`` maps bus names to ``DrakeLcmInterface`` objects (the station's LCM buses);
    ``stale_after_s``: a reading older than this is flagged stale (the supervisor's
    ``ft_timeout``).
    """
    mounting = make_mounting(ft)
    if ft.protocol == "netft":

        n = ft.netft
        return NetFtClient(
            n.host, n.port, CountsScale(n.counts_per_force, n.counts_per_torque),
            mounting=mounting, stale_after_s=stale_after_s, restart_after_s=n.restart_after_s,
            local_address=(netft_local_host(n), n.local_port),
        )
    if ft.protocol == "lcm":

        buses = lcm_buses or {}
        if ft.lcm.lcm_bus not in buses:
            raise HardwareConfigError(
                f"ft.lcm.lcm_bus: no LCM bus {ft.lcm.lcm_bus!r}; have {sorted(buses)}"
            )
        # The station's LcmInterfaceSystem pumps the bus during simulation.
        return LcmForceTorqueSource(
            buses[ft.lcm.lcm_bus], ft.lcm.channel, mounting=mounting,
            stale_after_s=stale_after_s, handle_subscriptions=False,
        )
    raise HardwareConfigError(f"ft.protocol: 'netft' or 'lcm', got {ft.protocol!r}")


def make_video_source(v: VideoCaptureConfig, *, stale_after_s: float):
    """A ``VideoCaptureSource`` (not yet opened) for the configuration; a frame older than
    ``stale_after_s`` is flagged stale (the supervisor's ``image_timeout``)."""

    crop = CropRect.from_sequence(v.crop) if v.crop else None
    return VideoCaptureSource(
        v.source, crop, stale_after_s=stale_after_s, loop=v.loop,
        reconnect_after_s=v.reconnect_after_s,
    )
