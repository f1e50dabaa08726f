"""``drake.lcmt_force_torque`` over LCM: the alternative F/T source (e.g. a vendor driver process
that already publishes LCM, or the mock hardware).

The message has ``timestamp`` (int64, **milliseconds**, per its LCM definition) and
``fx, fy, fz, tx, ty, tz`` (N, N·m) in the sensor's own frame; ``SensorMounting`` maps it to T as
for the Net F/T. ``LcmForceTorqueSource`` has the same ``poll()`` contract as
``netft.NetFtClient``: it never raises on bad input, rejects and counts undecodable, non-finite and
out-of-order (timestamp going backwards) messages (after ``resync_after`` in a row it follows
the new clock: the publisher restarted), and flags a reading older than
``stale_after_s`` of host monotonic time as stale.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
from drake import lcmt_force_torque
from numpy.typing import ArrayLike

from drake_us.hardware.mounting import SensorMounting, WrenchSample

DEFAULT_CHANNEL = "FT_SENSOR"


def make_force_torque_message(wrench: ArrayLike, timestamp_ms: int):
    """An ``lcmt_force_torque`` from a (6,) wrench (N, N·m) and a timestamp in milliseconds."""

    w = np.asarray(wrench, dtype=np.float64).reshape(-1)
    if w.shape != (6,) or not np.all(np.isfinite(w)):
        raise ValueError(f"lcmt_force_torque: wrench must be 6 finite numbers, got {w}")
    msg = lcmt_force_torque()
    msg.timestamp = int(timestamp_ms)
    msg.fx, msg.fy, msg.fz, msg.tx, msg.ty, msg.tz = (float(x) for x in w)
    return msg


def publish_force_torque(lcm, channel: str, wrench: ArrayLike, timestamp_ms: int) -> None:
    """Publishes one wrench on ``channel`` of a ``pydrake.lcm.DrakeLcmInterface``."""
    lcm.Publish(channel=channel, buffer=make_force_torque_message(wrench, timestamp_ms).encode())


class LcmForceTorqueSource:
    """Subscribes to ``lcmt_force_torque`` on ``channel`` and keeps the newest valid message.

    Args:
      lcm: a ``pydrake.lcm.DrakeLcm`` (``memq://`` in tests, ``udpm://...?ttl=0`` across processes).
      handle_subscriptions: if True, ``poll()`` pumps ``lcm.HandleSubscriptions(0)`` itself; set it
        False when something else (e.g. Drake's ``LcmInterfaceSystem``) already pumps this LCM.
    """

    def __init__(
        self,
        lcm,
        channel: str = DEFAULT_CHANNEL,
        *,
        mounting: SensorMounting | None = None,
        stale_after_s: float = 0.05,
        handle_subscriptions: bool = True,
        resync_after: int = 8,
        clock: Callable[[], float] = time.monotonic,
    ):
        if stale_after_s <= 0:
            raise ValueError("LcmForceTorqueSource: stale_after_s must be > 0")
        self.lcm = lcm
        self.channel = channel
        self.mounting = mounting or SensorMounting()
        self.stale_after_s = float(stale_after_s)
        self.handle_subscriptions = handle_subscriptions
        self.clock = clock
        self.resync_after = int(resync_after)
        self._behind = 0
        self.counters = dict.fromkeys(
            ("accepted", "decode_error", "non_finite", "out_of_order", "restart"), 0
        )
        self._latest: WrenchSample | None = None
        self._pending: tuple[int, np.ndarray, float] | None = None
        self._last_timestamp: int | None = None
        lcm.Subscribe(channel=channel, handler=self._on_message)

    def _on_message(self, data: bytes) -> None:

        try:
            msg = lcmt_force_torque.decode(data)
        except Exception:  # noqa: BLE001 - any undecodable input is counted, never raised
            self.counters["decode_error"] += 1
            return
        w = np.array([msg.fx, msg.fy, msg.fz, msg.tx, msg.ty, msg.tz], dtype=np.float64)
        if not np.all(np.isfinite(w)):
            self.counters["non_finite"] += 1
            return
        if self._last_timestamp is not None and msg.timestamp < self._last_timestamp:
            self._behind += 1
            if self._behind < self.resync_after:
                self.counters["out_of_order"] += 1
                return
            self.counters["restart"] += 1  # the publisher restarted its clock
        self._behind = 0
        self._last_timestamp = int(msg.timestamp)
        self.counters["accepted"] += 1
        self._pending = (int(msg.timestamp), w, self.clock())

    def poll(self, now: float | None = None) -> WrenchSample | None:
        """Handles pending messages; the newest sample (``stale`` if old) or ``None`` before any."""
        if self.handle_subscriptions:
            self.lcm.HandleSubscriptions(0)
        t = self.clock() if now is None else float(now)
        if self._pending is not None:
            stamp, w, rx = self._pending
            self._pending = None
            self._latest = WrenchSample(
                wrench_T=self.mounting.to_T(w), host_time=rx, sequence=stamp, stale=False
            )
        if self._latest is None:
            return None
        stale = (t - self._latest.host_time) > self.stale_after_s
        if stale != self._latest.stale:
            self._latest = self._latest.with_stale(stale)
        return self._latest
