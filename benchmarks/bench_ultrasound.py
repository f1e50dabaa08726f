"""Frames per second of the ultrasound simulator at 224x224 (batch of one and batched).

Usage: python benchmarks/bench_ultrasound.py [--volunteer 13] [--frames 400] [--batch 32]
       [--repeats 5] [--threads 2]

Poses are a realistic scanning jitter around the nominal view (tilts up to ±15°, offsets ±10 mm,
forces 3-20 N), so the organ windows and coupling vary from frame to frame. Reports, in frames per
second, the best and the median of ``--repeats`` timed passes, in wall-clock time and in CPU time
of this process (all its threads, ``time.process_time``); the machine may be shared, so the best
pass is the least disturbed one. "Fastest frame" is the shortest single-frame render of all
passes (wall clock, batch of one): what a frame costs when nothing else takes the core.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import cv2
import numpy as np

from drake_us.anatomy import make_patient
from drake_us.geometry import quat_from_axis_angle, quat_multiply
from drake_us.ultrasound import UltrasoundSimulator


def poses(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    tilt = np.radians(rng.uniform(-15, 15, n))
    rock = np.radians(rng.uniform(-15, 15, n))
    yaw = np.radians(rng.uniform(-20, 20, n))
    q = quat_multiply(quat_multiply(quat_from_axis_angle([0, 0, 1], yaw),
                                    quat_from_axis_angle([0, 1, 0], tilt)),
                      quat_from_axis_angle([1, 0, 0], rock))
    p = np.column_stack([rng.uniform(-0.01, 0.01, n), rng.uniform(-0.01, 0.01, n), np.zeros(n)])
    f = rng.uniform(3.0, 20.0, n)
    return q, p, f


def _model_name() -> str:
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--volunteer", type=int, default=13)
    ap.add_argument("--frames", type=int, default=400)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--threads", type=int, default=None,
                    help="worker threads of render_batch (default: the simulator's, up to 2)")
    args = ap.parse_args()
    if min(args.frames, args.batch, args.repeats) < 1:
        ap.error("--frames, --batch and --repeats must be >= 1")
    load = os.getloadavg()
    sim = UltrasoundSimulator(make_patient(args.volunteer), threads=args.threads)
    q, p, f = poses(args.frames)
    sim.render(q[0], p[0], f[0])  # warm-up (scatterer tile, frame buffers)
    sim.render_batch(q[:2], p[:2], f[:2])  # and the worker threads' buffers

    single, batched, single_cpu, batched_cpu = [], [], [], []
    fastest = np.inf
    for _ in range(args.repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        for i in range(args.frames):
            t = time.perf_counter()
            sim.render(q[i], p[i], f[i])
            fastest = min(fastest, time.perf_counter() - t)
        single.append(args.frames / (time.perf_counter() - t0))
        single_cpu.append(args.frames / (time.process_time() - c0))
        t0, c0 = time.perf_counter(), time.process_time()
        for s in range(0, args.frames, args.batch):
            sim.render_batch(q[s:s + args.batch], p[s:s + args.batch], f[s:s + args.batch])
        batched.append(args.frames / (time.perf_counter() - t0))
        batched_cpu.append(args.frames / (time.process_time() - c0))
    print(f"machine: {_model_name()}, {os.cpu_count()} CPUs, python {platform.python_version()}, "
          f"numpy {np.__version__}, opencv {cv2.__version__} ({cv2.getNumThreads()} threads)")
    print(f"volunteer {args.volunteer}, {args.frames} frames x {args.repeats} passes, image "
          f"224x224, {sim.probe.elements} lines x {sim.probe.samples_per_line} samples, "
          f"render_batch on {sim.threads} thread(s)")
    print(f"load average (1 min) before: {load[0]:.2f}, after: {os.getloadavg()[0]:.2f}; the "
          "wall-clock figures count other processes' use of the cores, the CPU-time figures "
          "(frames per CPU-second of this process, all its threads) much less so")
    print(f"batch of 1 : wall best {max(single):7.1f} fps, median {np.median(single):7.1f} fps; "
          f"CPU-time best {max(single_cpu):7.1f} fps, median {np.median(single_cpu):7.1f} fps")
    print(f"batch of {args.batch:<2d}: wall best {max(batched):7.1f} fps, "
          f"median {np.median(batched):7.1f} fps; CPU-time best {max(batched_cpu):7.1f} fps, "
          f"median {np.median(batched_cpu):7.1f} fps")
    print(f"fastest frame (batch of 1, wall): {fastest * 1e3:.2f} ms = {1.0 / fastest:.0f} fps")


if __name__ == "__main__":
    main()
