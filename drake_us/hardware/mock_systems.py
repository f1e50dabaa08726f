"""The device side of the mock hardware as Drake systems: a simulated station's sensor outputs
served over the real protocols, for ``sims/mock_hardware.py``.

- ``NetFtMockSystem``: input ``wrench_T`` (the simulated sensor's gravity-compensated wrench) and
  optionally ``pose_WT``; adds back what a real sensor also measures (bias and the probe's gravity
  load from an ``FtCalibration``), maps into the sensor's own axes (``SensorMounting.from_T``) and
  serves it with a ``MockNetFtServer`` (RDT over UDP).
- ``LcmForceTorquePublisherSystem``: the same reading as ``lcmt_force_torque`` on an LCM channel.
- ``MjpegMockSystem``: input ``image`` (``ImageGrey8U`` 224×224 as the simulated probe outputs),
  drawn into the crop rectangle of a scanner "screen" (default 1920×1080, the rest a grey UI)
  and served as MJPEG over HTTP with a ``MockMjpegServer``.

The systems copy their inputs in periodic publish events (so the servers always send the newest
value at their own rate, like the devices); servers start on the first event or ``start()``.
"""

from __future__ import annotations

import threading

import cv2
import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem
from pydrake.systems.sensors import ImageGrey8U

from drake_us.hardware.gravity import FtCalibration
from drake_us.hardware.lcm_ft import publish_force_torque
from drake_us.hardware.mjpeg import MockMjpegServer
from drake_us.hardware.mounting import SensorMounting
from drake_us.hardware.netft import CountsScale, MockNetFtServer
from drake_us.hardware.video import IMAGE_SIZE, CropRect

#: Where the mock scanner draws the ultrasound image on its 1920x1080 screen (x, y, w, h).
DEFAULT_SCREEN_CROP = CropRect(600, 200, 720, 640)


class _RawWrenchMixin:
    """Turns the simulated compensated wrench back into what the real sensor reads."""

    def _declare_wrench_inputs(self, calibration, mounting):
        self._cal = calibration
        self._mount = mounting or SensorMounting()
        self._wrench = self.DeclareVectorInputPort("wrench_T", 6)
        self._pose = self.DeclareVectorInputPort("pose_WT", 7)

    def sensor_reading(self, context) -> np.ndarray:
        """(6,) the reading in the sensor's own axes (N, N·m)."""
        w = np.asarray(self._wrench.Eval(context), dtype=np.float64)
        if self._cal is not None:
            if self._pose.HasValue(context):
                w = w + self._cal.load_wrench(np.asarray(self._pose.Eval(context))[:4])
            elif self._cal.mass_kg > 0:
                raise RuntimeError(
                    f"{type(self).__name__}: input port 'pose_WT' must be connected to add the "
                    "probe's gravity load"
                )
            else:
                w = w + np.asarray(self._cal.bias)
        return self._mount.from_T(w)


class NetFtMockSystem(_RawWrenchMixin, LeafSystem):
    """Serves the input wrench as an ATI Net F/T (RDT over UDP) at ``address``.

    Args:
      calibration: bias and probe inertia to add back (``None``: serve the wrench as is).
      mounting: the sensor's axes/sign relative to T (the hardware side uses the same).
      update_rate_hz: how often the input is sampled; ``rdt_rate_hz``: records sent per second.
    """

    def __init__(
        self,
        calibration: FtCalibration | None = None,
        mounting: SensorMounting | None = None,
        scale: CountsScale | None = None,
        *,
        host: str = "127.0.0.1",
        port: int = 0,
        update_rate_hz: float = 500.0,
        rdt_rate_hz: float = 1000.0,
        server=None,
        network=None,
    ):
        LeafSystem.__init__(self)
        self._declare_wrench_inputs(calibration, mounting)
        self._lock = threading.Lock()
        self._latest = np.zeros(6)
        #: ``server``: a ready server with ``update(wrench)``, ``start``, ``stop``, ``pause``,
        #: ``address`` (e.g. ``ProcessNetFtServer``) instead of an in-process MockNetFtServer.
        #: ``network``: ``NetworkFaults`` of the in-process server's link.
        self.server = server if server is not None else MockNetFtServer(
            self._current, scale, host=host, port=port, rate_hz=rdt_rate_hz, network=network)
        self.DeclarePeriodicPublishEvent(1.0 / update_rate_hz, 0.0, self._publish)

    @property
    def address(self) -> tuple[str, int]:
        return self.server.address

    def _current(self, t: float) -> np.ndarray:
        with self._lock:
            return self._latest.copy()

    def _publish(self, context) -> None:
        reading = self.sensor_reading(context)
        with self._lock:
            self._latest = reading
        update = getattr(self.server, "update", None)
        if update is not None:
            update(reading)
        self.server.start()

    def start(self) -> None:
        self.server.start()

    def close(self) -> None:
        self.server.stop()


class LcmForceTorquePublisherSystem(_RawWrenchMixin, LeafSystem):
    """Publishes the input wrench as ``lcmt_force_torque`` (timestamp: context time in ms)."""

    def __init__(
        self,
        lcm,
        channel: str = "FT_SENSOR",
        calibration: FtCalibration | None = None,
        mounting: SensorMounting | None = None,
        *,
        rate_hz: float = 500.0,
    ):
        LeafSystem.__init__(self)
        self._declare_wrench_inputs(calibration, mounting)
        self._lcm = lcm
        self._channel = channel
        self.DeclarePeriodicPublishEvent(1.0 / rate_hz, 0.0, self._publish)

    def _publish(self, context) -> None:
        publish_force_torque(self._lcm, self._channel, self.sensor_reading(context),
                             int(round(context.get_time() * 1000)))


class MjpegMockSystem(LeafSystem):
    """Serves the input ultrasound image inside a scanner screen as MJPEG over HTTP (``url``).

    Args:
      crop: where the 224×224 image is drawn on the screen (scaled to the rectangle); the hardware
        side's ``VideoCaptureConfig.crop`` must name the same rectangle.
      screen_size: (width, height) of the screen (px).
      fps: frames per second the server sends; ``update_rate_hz``: how often the input is read.
    """

    def __init__(
        self,
        crop: CropRect = DEFAULT_SCREEN_CROP,
        screen_size: tuple[int, int] = (1920, 1080),
        *,
        fps: float = 30.0,
        update_rate_hz: float = 10.0,
        host: str = "127.0.0.1",
        port: int = 0,
    ):
        super().__init__()
        w, h = screen_size
        crop.validate(w, h, "MjpegMockSystem screen")
        self._crop = crop
        self._screen = np.full((h, w), 128, np.uint8)  # the scanner's UI around the image
        self._screen[crop.y : crop.y + crop.h, crop.x : crop.x + crop.w] = 0
        self._lock = threading.Lock()
        self._image = self.DeclareAbstractInputPort(
            "image", AbstractValue.Make(ImageGrey8U(IMAGE_SIZE, IMAGE_SIZE))
        )
        self.server = MockMjpegServer(self._current, fps=fps, host=host, port=port)
        self.DeclarePeriodicPublishEvent(1.0 / update_rate_hz, 0.0, self._publish)

    @property
    def url(self) -> str:
        return self.server.url

    def _current(self, t: float) -> np.ndarray:
        with self._lock:
            return self._screen.copy()

    def _publish(self, context) -> None:
        img = np.asarray(self._image.Eval(context).data)[:, :, 0]
        c = self._crop
        patch = cv2.resize(img, (c.w, c.h), interpolation=cv2.INTER_LINEAR)
        with self._lock:
            self._screen[c.y : c.y + c.h, c.x : c.x + c.w] = patch
        self.server.start()

    def start(self) -> None:
        self.server.start()

    def close(self) -> None:
        self.server.stop()
