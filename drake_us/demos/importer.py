"""Import a real recording: a scanner screen-capture video plus the probe holder's text log.

The log has one sample per line, whitespace separated::

    mark time qw qx qy qz Fx Fy Fz Tx Ty Tz

``mark`` is the recorder's event marker (kept as the group attribute ``marks``), ``time`` in
seconds, the quaternion ``q_SP`` (w, x, y, z) relative to the start pose, and the wrench in the
sensor frame T (N, N·m). Blank lines and lines starting with ``#`` are skipped.

Synchronisation: video time ``t_video = (t_log - t_log[0]) + offset_s``; each log sample takes the
video frame whose timestamp is nearest. Frames are cropped to the scanner's image rectangle,
converted to grayscale and scaled to 224×224 (``cv2.INTER_AREA``), the paper's preprocessing.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from drake_us.checks import MAX_RATE_HZ, WRENCH_LIMITS, check_range, check_wrench
from drake_us.demos.dataset import (
    IMAGE_SHAPE,
    DatasetError,
    DatasetWriter,
    Demo,
    DemoDataset,
    group_name,
)

LOG_FIELDS = ("mark", "time", "qw", "qx", "qy", "qz", "Fx", "Fy", "Fz", "Tx", "Ty", "Tz")
#: An IMU quaternion whose norm is off by more than this is rejected, not renormalised.
QUAT_NORM_TOL = 0.02


class RecordingError(ValueError):
    """Bad input to the importer; the message names the file and the line or frame."""


@dataclass
class RecordingLog:
    """Parsed log: ``time`` [T] s, ``quat`` [T,4] (w,x,y,z) unit, ``wrench`` [T,6], ``mark`` [T]."""

    time: np.ndarray
    quat: np.ndarray
    wrench: np.ndarray
    mark: np.ndarray
    lines: np.ndarray  # 1-based line number of each sample, for error messages


def parse_log(path: str | os.PathLike) -> RecordingLog:
    """Reads and checks a recorder log; RecordingError naming the line for any bad line."""
    path = Path(path)
    if not path.is_file():
        raise RecordingError(f"{path}: no such log file")
    rows, lines = [], []
    with open(path, encoding="utf-8", errors="replace") as f:
        for n, raw in enumerate(f, start=1):
            s = raw.strip()
            if not s or s.startswith("#"):
                continue
            parts = s.replace(",", " ").split()
            if len(parts) != len(LOG_FIELDS):
                raise RecordingError(
                    f"{path}:{n}: expected {len(LOG_FIELDS)} fields ({' '.join(LOG_FIELDS)}), "
                    f"got {len(parts)}"
                )
            vals = []
            for name, tok in zip(LOG_FIELDS, parts):
                try:
                    v = float(tok)
                except ValueError:
                    raise RecordingError(f"{path}:{n}: field {name} = {tok!r} is not a number") \
                        from None
                if not np.isfinite(v):
                    raise RecordingError(f"{path}:{n}: field {name} = {tok!r} is not finite")
                vals.append(v)
            rows.append(vals)
            lines.append(n)
    if not rows:
        raise RecordingError(f"{path}: no samples")
    a = np.asarray(rows, dtype=np.float64)
    ln = np.asarray(lines)
    t = a[:, 1]
    back = np.nonzero(np.diff(t) <= 0)[0]
    if back.size:
        i = back[0] + 1
        raise RecordingError(f"{path}:{ln[i]}: time {t[i]} does not increase "
                           f"(previous sample, line {ln[i - 1]}: {t[i - 1]})")
    over = np.nonzero(np.any(np.abs(a[:, 6:12]) > np.asarray(WRENCH_LIMITS), axis=1))[0]
    if over.size:  # a wrench beyond any F/T sensor's range: corrupt or in the wrong units
        check_wrench(a[over[0], 6:12], f"{path}:{ln[over[0]]}: wrench", error=RecordingError)
    q = a[:, 2:6]
    norm = np.linalg.norm(q, axis=1)
    bad = np.nonzero(np.abs(norm - 1.0) > QUAT_NORM_TOL)[0]
    if bad.size:
        i = bad[0]
        raise RecordingError(f"{path}:{ln[i]}: quaternion norm {norm[i]:.4f} is not unit "
                           f"(tolerance {QUAT_NORM_TOL})")
    return RecordingLog(time=t, quat=q / norm[:, None], wrench=a[:, 6:12], mark=a[:, 0], lines=ln)


def parse_crop(text: str) -> tuple[int, int, int, int]:
    """'x,y,w,h' -> ints; RecordingError for a malformed or non-positive rectangle."""
    try:
        x, y, w, h = (int(v) for v in text.split(","))
    except ValueError:
        raise RecordingError(f"--crop {text!r}: expected four integers x,y,w,h") from None
    if x < 0 or y < 0 or w <= 0 or h <= 0:
        raise RecordingError(f"--crop {text!r}: x, y must be >= 0 and w, h > 0")
    return x, y, w, h


def preprocess_frame(frame: np.ndarray, crop: tuple[int, int, int, int]) -> np.ndarray:
    """Crop (x, y, w, h), grayscale, scale to 224×224 uint8 (the paper's preprocessing)."""
    import cv2

    x, y, w, h = crop
    roi = frame[y:y + h, x:x + w]
    gray = cv2.cvtColor(roi, cv2.COLOR_BGR2GRAY) if roi.ndim == 3 else roi
    return cv2.resize(gray, IMAGE_SHAPE[::-1], interpolation=cv2.INTER_AREA).astype(np.uint8)


def check_crop(crop: tuple[int, int, int, int], width: int, height: int, source: str) -> None:
    x, y, w, h = crop
    if x + w > width or y + h > height:
        raise RecordingError(
            f"--crop {x},{y},{w},{h} lies outside the {width}x{height} frames of {source}"
        )


def read_synchronised_frames(video: str | os.PathLike, times_s: np.ndarray,
                             crop: tuple[int, int, int, int], offset_s: float = 0.0,
                             progress: bool = False) -> np.ndarray:
    """Decodes ``video`` once, returning for each log time the preprocessed nearest frame."""
    import cv2

    video = str(video)
    if not Path(video).is_file():
        raise RecordingError(f"{video}: no such video file")
    cap = cv2.VideoCapture(video)
    if not cap.isOpened():
        raise RecordingError(f"{video}: cannot be opened as a video")
    try:
        fps = cap.get(cv2.CAP_PROP_FPS)
        if not (np.isfinite(fps) and fps > 0):
            raise RecordingError(f"{video}: reports no frame rate")
        width = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH))
        height = int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        check_crop(crop, width, height, video)
        want = (times_s - times_s[0]) + offset_s
        if want[0] < 0:
            raise RecordingError(
                f"--offset {offset_s}: the first log sample falls before the video")
        # Frame i shows video time i / fps; sample j takes the nearest frame.
        targets = np.rint(want * fps).astype(np.int64)
        out = np.empty((len(targets), *IMAGE_SHAPE), np.uint8)
        j, i = 0, 0
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=len(targets), desc="import frames", unit="frame")
        while j < len(targets):
            ok, frame = cap.read()
            if not ok:
                raise RecordingError(
                    f"{video}: ended after {i} frames ({i / fps:.2f} s at {fps:g} fps) but the "
                    f"log needs frames up to {targets[-1]} (t = {want[-1]:.2f} s); sample "
                    f"{j + 1} of {len(targets)} has no frame"
                )
            while j < len(targets) and targets[j] == i:
                out[j] = preprocess_frame(frame, crop)
                j += 1
                if bar is not None:
                    bar.update(1)
            i += 1
        if bar is not None:
            bar.close()
        return out
    finally:
        cap.release()


def import_recording(video: str | os.PathLike, log: str | os.PathLike,
                     crop: tuple[int, int, int, int], volunteer: int, demo: int,
                     out: str | os.PathLike, offset_s: float = 0.0, rate_hz: float = 10.0,
                     progress: bool = False) -> Demo:
    """Builds one demonstration from a video and a log and appends it to ``out`` atomically.

    Everything is read and checked before the output file is touched; on any error the output
    file is left exactly as it was. Concurrent imports into one file are serialised by the
    writer's lock (each waits for the one before), so every demonstration lands in it.
    """
    check_range(offset_s, "--offset", 0.0, unit="s", error=RecordingError)
    check_range(rate_hz, "--rate", 0.0, MAX_RATE_HZ, lo_open=True, unit="Hz", error=RecordingError)
    out_path = Path(out)
    if out_path.is_dir():
        raise DatasetError(f"{out_path}: is a directory, not a data-set file")
    if out_path.exists():  # fail before decoding the video, not after
        with DemoDataset(out_path) as ds:
            if (volunteer, demo) in ds:
                raise DatasetError(f"{out_path}, demo {group_name(volunteer, demo)}: already in "
                                   "the file")
    rec = parse_log(log)
    images = read_synchronised_frames(video, rec.time, crop, offset_s, progress=progress)
    d = Demo(volunteer=volunteer, demo=demo, images=images, quat=rec.quat, wrench=rec.wrench,
             time=rec.time - rec.time[0], rate_hz=rate_hz, source="import",
             attrs={"video": str(video), "log": str(log), "crop": np.asarray(crop),
                    "offset_s": float(offset_s), "marks": rec.mark})
    d.validate(out)
    with DatasetWriter(out, mode="a") as w:
        w.add(d)
    return d
