"""Thin Drake LeafSystems over the hardware drivers, with the simulated station's port names.

- ``ForceTorqueSensorSystem``: polls a wrench source (``NetFtClient``, ``LcmForceTorqueSource``)
  and outputs the gravity-compensated wrench ``wrench_T`` (as ``drake_us.systems.ft_sensor.
  FtSensor`` does in simulation), the raw reading, a staleness flag and the reading's age.
- ``VideoCaptureSystem``: polls a ``VideoCaptureSource`` and outputs ``image`` as ``ImageGrey8U``
  224×224 and ``frame_index`` (as ``drake_us.systems.ultrasound_probe.UltrasoundProbe``), plus
  staleness, age and timestamps.
- ``LcmChannelAgeSystem``: age of the newest message on an LCM channel (e.g. ``IIWA_STATUS``).
- ``WatchdogSystem``: ages of named streams in, ``hold`` out (latched), per-stream stale mask.
- ``AddHardwareSensors``: all of the above for a ``HardwareConfig``, ages wired to the watchdog.

Every reading lives in the context's state, updated by periodic events, so a new context (or a
simulator reset) starts from "nothing received yet, stale"; outputs depend only on that state.
Ages are host monotonic seconds measured at the last update; ``inf`` before the first sample.
A hardware diagram runs with ``Simulator.set_target_realtime_rate(1.0)``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem
from pydrake.systems.sensors import ImageGrey8U

from drake_us.geometry import from_drake_transform
from drake_us.hardware.config import (
    load_calibration,
    make_video_source,
    make_wrench_source,
    validate_hardware_config,
)
from drake_us.hardware.gravity import FtCalibration
from drake_us.hardware.video import IMAGE_SIZE, VideoCaptureSource
from drake_us.hardware.watchdog import LcmChannelMonitor, stale_streams, validate_timeouts


def _period(rate_hz: float, who: str) -> float:
    if not (math.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f"{who}: rate_hz must be a positive number, got {rate_hz}")
    return 1.0 / float(rate_hz)


class ForceTorqueSensorSystem(LeafSystem):
    """F/T sensor driver as a Drake system.

    Args:
      source: object with ``poll() -> WrenchSample | None`` and a ``clock`` (NetFtClient,
        LcmForceTorqueSource); started on the first update if it has ``start``/``is_open``.
      calibration: bias and probe inertia for gravity compensation; ``None``: outputs the raw
        reading (e.g. when the sensor was biased in place and the probe orientation is fixed).
      rate_hz: poll rate (Hz).
    Input port:
      pose_WT: (7,) pose of the sensor frame T in the world, (w, x, y, z, px, py, pz) as
        ``drake_us.systems.frame_pose.RelativeFramePose`` outputs; only the rotation is used (W's
        -z is gravity). Needed when the calibration has a mass.
    Output ports:
      wrench_T: (6,) gravity-compensated wrench the probe applies to the patient, in T (N, N·m).
      wrench_T_raw: (6,) the reading mapped into T before compensation.
      stale: (1,) 1.0 if no fresh reading (never received, or older than the source's threshold).
      age_s: (1,) host seconds since the newest reading at the last update (inf if none).
    State (discrete, 14): wrench_T (6), raw (6), stale, age.
    """

    def __init__(self, source, calibration: FtCalibration | None = None, rate_hz: float = 500.0,
                 wait_on_init_s: float = 0.0):
        super().__init__()
        self._source = source
        self._cal = calibration
        self._wait = float(wait_on_init_s)
        self._pose = self.DeclareVectorInputPort("pose_WT", 7)
        x0 = np.concatenate([np.zeros(12), [1.0, np.inf]])
        self._state = self.DeclareDiscreteState(x0)
        self.DeclarePeriodicDiscreteUpdateEvent(_period(rate_hz, "ForceTorqueSensorSystem"), 0.0,
                                                self._update)
        # A discrete initialization update runs after the unrestricted ones (the LCM arm-status
        # subscriber's), so the sensor pose it compensates with is the measured one.
        self.DeclareInitializationDiscreteUpdateEvent(self._initialize)
        deps = {self.xd_ticket()}
        self.DeclareVectorOutputPort("wrench_T", 6, self._slice(0, 6), prerequisites_of_calc=deps)
        self.DeclareVectorOutputPort("wrench_T_raw", 6, self._slice(6, 12),
                                     prerequisites_of_calc=deps)
        self.DeclareVectorOutputPort("stale", 1, self._slice(12, 13), prerequisites_of_calc=deps)
        self.DeclareVectorOutputPort("age_s", 1, self._slice(13, 14), prerequisites_of_calc=deps)

    @property
    def source(self):
        return self._source

    def _slice(self, a: int, b: int):
        def calc(context, output: BasicVector) -> None:
            output.SetFromVector(context.get_discrete_state(self._state).get_value()[a:b])

        return calc

    def _initialize(self, context, discrete_state) -> None:
        """With ``wait_on_init_s`` > 0: starts the driver, waits (wall clock) for the first
        reading (``RuntimeError`` naming the source if none arrives) and stores it."""
        if self._wait <= 0:
            return
        src = self._source
        if hasattr(src, "is_open") and not src.is_open:
            src.start()
        end = time.monotonic() + self._wait
        while src.poll() is None:
            if time.monotonic() > end:
                raise RuntimeError(
                    f"ForceTorqueSensorSystem: no F/T reading from {_describe(src)} within "
                    f"{self._wait:g} s (is the sensor, or sims/mock_hardware.py, running?)"
                )
            time.sleep(0.002)
        self._update(context, discrete_state)

    def _update(self, context, discrete_state) -> None:
        src = self._source
        if hasattr(src, "is_open") and not src.is_open:
            src.start()
        sample = src.poll()
        x = np.array(context.get_discrete_state(self._state).get_value())
        if sample is not None:
            raw = np.asarray(sample.wrench_T, dtype=np.float64)
            if self._cal is None:
                comp = raw
            elif self._pose.HasValue(context):
                comp = self._cal.compensate(raw, np.asarray(self._pose.Eval(context))[:4])
            elif self._cal.mass_kg == 0:
                comp = raw - np.asarray(self._cal.bias)
            else:
                raise RuntimeError(
                    "ForceTorqueSensorSystem: input port 'pose_WT' must be connected for "
                    "gravity compensation (the calibration has a probe mass)"
                )
            age = max(0.0, src.clock() - sample.host_time)
            x = np.concatenate([comp, raw, [1.0 if sample.stale else 0.0, age]])
        else:
            x[12:] = [1.0, np.inf]
        discrete_state.get_mutable_vector(self._state).SetFromVector(x)


class VideoCaptureSystem(LeafSystem):
    """Ultrasound video capture as a Drake system (same ``image`` port as the simulated probe).

    Args:
      source: a ``VideoCaptureSource`` (opened on the first update if not yet open).
      rate_hz: update rate (Hz); 10 Hz is the data set's rate.
    Output ports:
      image: ``ImageGrey8U`` 224×224 (abstract): the newest preprocessed frame, zeros before any.
      frame_index: (1,) frames received so far (as the simulated probe's ``frame_index``).
      stale: (1,) 1.0 if no frame yet or the newest is older than the source's threshold.
      age_s: (1,) host seconds since the newest frame at the last update (inf if none).
      timestamps: (2,) the newest frame's stream time ``CAP_PROP_POS_MSEC``/1000 and host time (s).
    State: the image (abstract) and ``[frame_index, stale, age, stream_time, host_time]``.
    """

    def __init__(self, source: VideoCaptureSource, rate_hz: float = 10.0,
                 wait_on_init_s: float = 0.0):
        super().__init__()
        self._source = source
        self._wait = float(wait_on_init_s)
        if source.size != IMAGE_SIZE:
            raise ValueError(f"VideoCaptureSystem: source size must be {IMAGE_SIZE}")
        self._image_state = self.DeclareAbstractState(
            AbstractValue.Make(ImageGrey8U(IMAGE_SIZE, IMAGE_SIZE))
        )
        self._vec = self.DeclareDiscreteState(np.array([0.0, 1.0, np.inf, np.nan, np.nan]))
        self.DeclarePeriodicUnrestrictedUpdateEvent(_period(rate_hz, "VideoCaptureSystem"), 0.0,
                                                    self._update)
        self.DeclareInitializationUnrestrictedUpdateEvent(self._initialize)
        self.DeclareAbstractOutputPort(
            "image", lambda: AbstractValue.Make(ImageGrey8U(IMAGE_SIZE, IMAGE_SIZE)),
            self._out_image, prerequisites_of_calc={self.all_state_ticket()},
        )
        deps = {self.xd_ticket()}
        for name, a, b in (("frame_index", 0, 1), ("stale", 1, 2), ("age_s", 2, 3),
                           ("timestamps", 3, 5)):
            self.DeclareVectorOutputPort(name, b - a, self._slice(a, b), prerequisites_of_calc=deps)

    @property
    def source(self) -> VideoCaptureSource:
        return self._source

    def _slice(self, a: int, b: int):
        def calc(context, output: BasicVector) -> None:
            output.SetFromVector(context.get_discrete_state(self._vec).get_value()[a:b])

        return calc

    def _out_image(self, context, output) -> None:
        output.set_value(context.get_abstract_state(int(self._image_state)).get_value())

    def _initialize(self, context, state) -> None:
        """With ``wait_on_init_s`` > 0: opens the source and waits (wall clock) for the
        first frame and raises ``RuntimeError`` naming the source if none arrives (a file
        source then plays from its second frame on)."""
        if self._wait <= 0:
            return
        end = time.monotonic() + self._wait
        while True:
            self._update(context, state)
            if state.get_discrete_state().get_vector(int(self._vec)).get_value()[0] > 0:
                return
            if time.monotonic() > end:
                raise RuntimeError(f"VideoCaptureSystem: no frame from {self._source!r} within "
                                   f"{self._wait:g} s")
            time.sleep(0.005)

    def _update(self, context, state) -> None:
        src = self._source
        if not src.is_open:
            src.open()
        frame, stale = src.poll()
        v = np.array(context.get_discrete_state(self._vec).get_value())
        if frame is None:
            v[1:3] = [1.0, np.inf]
        else:
            age = max(0.0, src.clock() - frame.host_time)
            if frame.index + 1 != int(v[0]):
                img = ImageGrey8U(IMAGE_SIZE, IMAGE_SIZE)
                img.mutable_data[:, :, 0] = frame.image
                state.get_mutable_abstract_state(int(self._image_state)).set_value(img)
            v = np.array([frame.index + 1, 1.0 if stale else 0.0, age, frame.stream_time_s,
                          frame.host_time])
        state.get_mutable_discrete_state(self._vec).SetFromVector(v)


class LcmChannelAgeSystem(LeafSystem):
    """Output ``age_s`` (1,): host seconds since the last message on an LCM channel (inf if none).

    ``monitor`` is an ``LcmChannelMonitor`` (the bus is pumped by the diagram's
    ``LcmInterfaceSystem``, or by the monitor itself if it was made with ``handle_subscriptions``).
    """

    def __init__(self, monitor: LcmChannelMonitor, rate_hz: float = 100.0):
        super().__init__()
        self._monitor = monitor
        self._state = self.DeclareDiscreteState(np.array([np.inf]))
        self.DeclarePeriodicDiscreteUpdateEvent(_period(rate_hz, "LcmChannelAgeSystem"), 0.0,
                                                self._update)
        self.DeclareInitializationDiscreteUpdateEvent(self._update)
        self.DeclareVectorOutputPort(
            "age_s", 1, lambda c, o: o.SetFromVector(c.get_discrete_state(self._state).get_value()),
            prerequisites_of_calc={self.xd_ticket()},
        )

    def _update(self, context, discrete_state) -> None:
        discrete_state.get_mutable_vector(self._state).SetFromVector([self._monitor.poll()])


class WatchdogSystem(LeafSystem):
    """Hold-and-retract decision from stream ages.

    Args:
      timeouts: stream name -> timeout (s); one input port ``<name>_age_s`` (1,) per stream.
      startup_grace_s: context time during which streams never seen (age inf) are tolerated.
      latch: once tripped, ``hold`` stays 1 for the rest of the run (a new context clears it).
    Output ports:
      hold: (1,) 1.0 = hold and retract.
      stale: (n,) 1.0 for each stream stale at the last update, in ``timeouts`` order.
      tripped_by: (n,) the ``stale`` mask of the update that tripped (zeros before a trip).
    State (discrete): ``[tripped, trip_time, stale (n), tripped_by (n)]``.
    """

    def __init__(
        self,
        timeouts: Mapping[str, float],
        *,
        startup_grace_s: float = 2.0,
        latch: bool = True,
        rate_hz: float = 100.0,
    ):
        super().__init__()
        self._timeouts = validate_timeouts(timeouts)
        self._names = list(self._timeouts)
        self._grace = float(startup_grace_s)
        self._latch = bool(latch)
        self._inputs = {n: self.DeclareVectorInputPort(f"{n}_age_s", 1) for n in self._names}
        n = len(self._names)
        self._state = self.DeclareDiscreteState(
            np.concatenate([[0.0, np.nan], np.zeros(2 * n)])
        )
        self.DeclarePeriodicDiscreteUpdateEvent(_period(rate_hz, "WatchdogSystem"), 0.0,
                                                self._update)
        deps = {self.xd_ticket()}
        self.DeclareVectorOutputPort("hold", 1, self._slice(0, 1), prerequisites_of_calc=deps)
        self.DeclareVectorOutputPort("stale", n, self._slice(2, 2 + n), prerequisites_of_calc=deps)
        self.DeclareVectorOutputPort("tripped_by", n, self._slice(2 + n, 2 + 2 * n),
                                     prerequisites_of_calc=deps)

    def _slice(self, a: int, b: int):
        def calc(context, output: BasicVector) -> None:
            output.SetFromVector(context.get_discrete_state(self._state).get_value()[a:b])

        return calc

    @property
    def stream_names(self) -> list[str]:
        return list(self._names)

    def trip_time(self, context) -> float:
        """Context time of the first trip (NaN if not tripped)."""
        return float(context.get_discrete_state(self._state).get_value()[1])

    def _update(self, context, discrete_state) -> None:
        t = context.get_time()
        x = np.array(context.get_discrete_state(self._state).get_value())
        ages = {}
        for name, port in self._inputs.items():
            if not port.HasValue(context):
                raise RuntimeError(f"WatchdogSystem: input port '{name}_age_s' is not connected")
            ages[name] = float(port.Eval(context)[0])
        stale = stale_streams(ages, self._timeouts, in_grace=t < self._grace)
        was = x[0] > 0.5
        tripped = bool(stale) or (self._latch and was)
        trip_time = (x[1] if was else t) if tripped else np.nan
        mask = [1.0 if n in stale else 0.0 for n in self._names]
        k = len(self._names)
        first = (x[2 + k:] if was else mask) if tripped else np.zeros(k)
        discrete_state.get_mutable_vector(self._state).SetFromVector(
            np.concatenate([[1.0 if tripped else 0.0, trip_time], mask, first])
        )


@dataclass
class HardwareSensors:
    """The systems ``AddHardwareSensors`` added (None where not configured)."""

    ft: ForceTorqueSensorSystem
    video: VideoCaptureSystem | None
    watchdog: WatchdogSystem
    arm_status_age: LcmChannelAgeSystem | None


def AddHardwareSensors(
    builder,
    hw,
    lcm_buses: Mapping[str, object] | None = None,
    *,
    arm_status: tuple[object, str] | None = None,
    with_video: bool = True,
    pump_lcm: bool = False,
    base_dir=None,
    wait_on_init_s: float = 0.0,
    ft_timeout_s: float,
    video_timeout_s: float,
) -> HardwareSensors:
    """Adds the F/T driver, the video capture and the watchdog for a ``HardwareConfig``.

    Args:
      builder: a ``DiagramBuilder``.
      hw: ``drake_us.hardware.config.HardwareConfig`` (validated here).
      lcm_buses: bus name -> ``DrakeLcmInterface`` (needed for ``ft.protocol: lcm``).
      arm_status: ``(lcm, channel)`` of the arm status (e.g. the iiwa bus and ``IIWA_STATUS``)
        to watch; None: the watchdog watches F/T (and video) only.
      with_video: add the video capture (False for a station without a scanner).
      pump_lcm: the arm-status monitor pumps its LCM itself (only when no ``LcmInterfaceSystem``
        for that bus is in the diagram).
      base_dir: directory that a relative ``ft.calibration_path`` is relative to.
      wait_on_init_s: initialization waits up to this long (wall clock) for the first F/T reading
        and video frame, then fails naming the source (0: start with nothing received).
      ft_timeout_s, video_timeout_s: staleness limits of the F/T reading and of the video frame
        (s): the scenario's ``controller.supervisor.ft_timeout`` and ``image_timeout``, so the
        drivers, the watchdog and the controller's supervisor agree.
    Wiring done here: each stream's ``age_s`` -> ``watchdog.<stream>_age_s``. Left to the caller:
    ``ft_sensor.pose_WT`` (the sensor's pose from the measured arm state), and exporting
    ``ft_sensor.wrench_T`` as ``ft.wrench_T``, ``video_capture.image`` as ``ultrasound.image`` and
    ``watchdog.hold`` to the controller. Subsystem names: ``ft_sensor``, ``video_capture``,
    ``arm_status_age``, ``watchdog``.
    """

    validate_hardware_config(hw)
    ft = builder.AddSystem(ForceTorqueSensorSystem(
        make_wrench_source(hw.ft, lcm_buses, stale_after_s=ft_timeout_s),
        load_calibration(hw.ft, base_dir),
        hw.ft.poll_rate_hz, wait_on_init_s,
    ))
    ft.set_name("ft_sensor")
    w = hw.watchdog
    timeouts = {"ft": float(ft_timeout_s)}
    video = None
    if with_video:
        source = make_video_source(hw.video, stale_after_s=video_timeout_s)
        source.open()  # configuration errors (no device, crop outside the frame) surface now
        video = builder.AddSystem(VideoCaptureSystem(source, hw.video.rate_hz, wait_on_init_s))
        video.set_name("video_capture")
        timeouts["video"] = float(video_timeout_s)
    arm = None
    if arm_status is not None:
        lcm, channel = arm_status
        monitor = LcmChannelMonitor(lcm, channel, handle_subscriptions=pump_lcm)
        arm = builder.AddSystem(LcmChannelAgeSystem(monitor, w.rate_hz))
        arm.set_name("arm_status_age")
        timeouts["arm"] = w.arm_status_timeout_s
    wd = builder.AddSystem(WatchdogSystem(
        timeouts, startup_grace_s=w.startup_grace_s, latch=w.latch, rate_hz=w.rate_hz
    ))
    wd.set_name("watchdog")
    builder.Connect(ft.GetOutputPort("age_s"), wd.GetInputPort("ft_age_s"))
    if video is not None:
        builder.Connect(video.GetOutputPort("age_s"), wd.GetInputPort("video_age_s"))
    if arm is not None:
        builder.Connect(arm.GetOutputPort("age_s"), wd.GetInputPort("arm_age_s"))
    return HardwareSensors(ft, video, wd, arm)


def _describe(source) -> str:
    if hasattr(source, "host") and hasattr(source, "port"):
        return f"Net F/T {source.host}:{source.port}"
    if hasattr(source, "channel"):
        return f"LCM channel {source.channel}"
    return type(source).__name__


class SensorPoseFromJointPositions(LeafSystem):
    """Pose of the F/T sensor frame T in the world from measured joint positions (forward
    kinematics on a model-only plant), for ``ForceTorqueSensorSystem.pose_WT`` on hardware.

    Args:
      plant: a finalized MultibodyPlant of the arm and probe holder only (e.g.
        ``drake_us.station.station.make_arm_plant()``), whose positions are the arm's joints.
      frame_T: the sensor frame on that plant; the simulated sensor uses
        ``plant.GetJointByName("ft_sensor_weld").frame_on_child()``.
      frame_W: the frame gravity is expressed in (default the plant's world frame; -z up).
    Input port ``position`` (nq,): measured joint positions (rad), e.g. ``iiwa.position_measured``.
    Output port ``pose_WT`` (7,): (w, x, y, z, px, py, pz), w >= 0.
    """

    def __init__(self, plant, frame_T, frame_W=None):
        super().__init__()

        self._from = from_drake_transform
        self._plant = plant
        self._plant_context = plant.CreateDefaultContext()
        self._T = frame_T
        self._W = frame_W if frame_W is not None else plant.world_frame()
        self._q = self.DeclareVectorInputPort("position", plant.num_positions())
        self.DeclareVectorOutputPort("pose_WT", 7, self._calc)

    def _calc(self, context, output: BasicVector) -> None:
        q = np.asarray(self._q.Eval(context))
        self._plant.SetPositions(self._plant_context, q)
        X = self._plant.CalcRelativeTransform(self._plant_context, self._W, self._T)
        quat, p = self._from(X)
        output.SetFromVector(np.concatenate([quat, p]))
