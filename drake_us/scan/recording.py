"""Recording a closed-loop scan: control-rate signal logs and the ultrasound frames.

``add_scan_loggers`` adds Drake ``VectorLogSink``s (their logs live in the context) for the
station's and the controller's signals; ``logs_to_arrays`` reads them back as one dict of arrays
on a common time base. ``FrameRecorder`` is a sink that, at the image rate, writes each
ultrasound frame to an MP4 file (``cv2.VideoWriter``, fourcc ``mp4v``), and keeps per-frame
time, phase, kidney fraction of the label map and the policy's stability verdict (a log of the
run, never read back by the simulation). The overlay and the encoding run on a writer thread
(OpenCV releases the GIL), beside the simulation rather than inside its steps; the file is
complete after ``close``.
"""

from __future__ import annotations

import queue
import threading
from pathlib import Path

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem
from pydrake.systems.primitives import LogVectorOutput
from pydrake.systems.sensors import ImageGrey8U, ImageLabel16I

from drake_us.control import Phase
from drake_us.ultrasound import kidney_fraction

#: (name in the arrays, system key, port name): what ``add_scan_loggers`` records.
CONTROL_SIGNALS = (
    ("q", "station", "iiwa.position_measured"),
    ("q_command", "controller", "iiwa_position"),
    ("pose", "station", "probe.pose_S"),
    ("wrench", "station", "ft.wrench_T"),
    ("wrench_true", "station", "ft.wrench_T_true"),
    ("target_quat", "controller", "target_q_SP"),
    ("target_fz", "controller", "target_fz"),
    ("phase", "controller", "phase"),
    ("fault", "controller", "fault"),
    ("diagnostics", "controller", "diagnostics"),
    ("policy_quat", "policy", "q_SP_target"),
    ("policy_wrench", "policy", "wrench_target"),
    ("stable", "policy", "stable"),
    ("log_likelihood", "policy", "log_likelihood"),
    ("component", "policy", "component"),
)


def add_scan_loggers(builder, station, systems, period_s: float) -> dict:
    """VectorLogSinks (publish period ``period_s``) for ``CONTROL_SIGNALS``; returns
    {name: sink}. ``systems`` is ``AddSkillScanController``'s result."""
    owners = {"station": station, "controller": systems.controller, "policy": systems.policy}
    sinks = {}
    for name, owner, port in CONTROL_SIGNALS:
        sink = LogVectorOutput(owners[owner].GetOutputPort(port), builder, period_s)
        sink.set_name(f"log_{name}")
        sinks[name] = sink
    return sinks


def logs_to_arrays(sinks: dict, root_context) -> dict:
    """{name: [N, size] array (1-D for scalars)} plus ``time`` [N] (s) from the sinks' logs in
    ``root_context``; every sink has the same publish period, so the rows line up."""
    out = {}
    n = None
    for name, sink in sinks.items():
        log = sink.FindLog(root_context)
        data = np.asarray(log.data()).T.copy()
        if n is None:
            n = data.shape[0]
            out["time"] = np.asarray(log.sample_times()).copy()
        m = min(n, data.shape[0])
        n = m
        out[name] = data[:, 0] if data.shape[1] == 1 else data
    return {k: v[:n] for k, v in out.items()}


class FrameRecorder(LeafSystem):
    """Writes the ultrasound frames to ``video_path`` and keeps per-frame statistics.

    Inputs: ``image`` (ImageGrey8U 224×224), ``labels`` (ImageLabel16I), ``phase`` (1),
    ``stable`` (1), ``wrench_T`` (6). Publishes every ``period_s`` from ``offset_s`` (sample just
    after the probe renders). ``video_path=None`` records statistics only. The frame carries a
    one-line overlay (time, phase, fz). If the MP4 writer cannot be opened, ``video_error`` says
    so and statistics are still kept.
    """

    def __init__(self, period_s: float, offset_s: float = 0.002,
                 video_path: str | Path | None = None, fps: float | None = None,
                 overlay: bool = True) -> None:
        super().__init__()

        self._kidney_fraction = kidney_fraction
        self._image = self.DeclareAbstractInputPort("image",
                                                    AbstractValue.Make(ImageGrey8U(224, 224)))
        self._labels = self.DeclareAbstractInputPort("labels",
                                                     AbstractValue.Make(ImageLabel16I(224, 224)))
        self._phase = self.DeclareVectorInputPort("phase", 1)
        self._stable = self.DeclareVectorInputPort("stable", 1)
        self._wrench = self.DeclareVectorInputPort("wrench_T", 6)
        self.DeclarePeriodicPublishEvent(period_s, offset_s, self._publish)
        self.overlay = overlay
        self.video_path = None if video_path is None else Path(video_path)
        self.video_error: str | None = None
        self._writer = None
        if self.video_path is not None:
            import cv2

            self.video_path.parent.mkdir(parents=True, exist_ok=True)
            fps = float(fps or 1.0 / period_s)
            w = cv2.VideoWriter(str(self.video_path), cv2.VideoWriter_fourcc(*"mp4v"), fps,
                                (224, 224), False)
            if w.isOpened():
                self._writer = w
                self._frames: queue.Queue = queue.Queue(maxsize=64)
                self._thread = threading.Thread(target=self._write_frames, args=(w,),
                                                name="frame-recorder-video", daemon=True)
                self._thread.start()
            else:
                self.video_error = (f"OpenCV could not open an MP4 writer (fourcc mp4v) for "
                                    f"{self.video_path}; no video written")
        self.time: list[float] = []
        self.phase: list[int] = []
        self.kidney_fraction: list[float] = []
        self.stable: list[float] = []

    def _publish(self, context) -> None:
        img = np.asarray(self._image.Eval(context).data)[:, :, 0]
        lab = np.asarray(self._labels.Eval(context).data)[:, :, 0]
        ph = int(round(float(self._phase.Eval(context)[0])))
        self.time.append(context.get_time())
        self.phase.append(ph)
        self.kidney_fraction.append(float(self._kidney_fraction(lab)))
        self.stable.append(float(self._stable.Eval(context)[0]))
        if self._writer is not None:
            text = None
            if self.overlay:
                fz = float(self._wrench.Eval(context)[2])
                name = Phase(ph).name if ph in Phase._value2member_map_ else str(ph)
                text = f"{context.get_time():5.1f}s {name} {fz:4.1f}N"
            self._frames.put((np.array(img, dtype=np.uint8, order="C"), text))

    def _write_frames(self, writer) -> None:
        """The writer thread: overlay and encode each queued frame until ``None``."""
        import cv2

        while (item := self._frames.get()) is not None:
            frame, text = item
            try:
                if text is not None:
                    cv2.putText(frame, text, (4, 216), cv2.FONT_HERSHEY_SIMPLEX, 0.4, 255, 1,
                                cv2.LINE_AA)
                writer.write(frame)
            except Exception as e:  # keep draining (a dead thread would block the simulation)
                self.video_error = f"OpenCV could not write a frame to {self.video_path}: {e}"
        writer.release()

    def close(self) -> None:
        """Finishes the video file (call once after the simulation): waits for the writer
        thread to encode the queued frames and closes the file."""
        if self._writer is not None:
            self._frames.put(None)
            self._thread.join()
            self._writer = None

    def arrays(self) -> dict:
        """Per-frame ``time`` (s), ``phase``, ``kidney_fraction``, ``stable`` as arrays."""
        return {"time": np.asarray(self.time), "phase": np.asarray(self.phase, dtype=np.int64),
                "kidney_fraction": np.asarray(self.kidney_fraction),
                "stable": np.asarray(self.stable)}
