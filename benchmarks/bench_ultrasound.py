"""Frames per second of the ultrasound simulator at 224x224 (batch of one and batched).

Usage: python benchmarks/bench_ultrasound.py [--volunteer 13] [--frames 400] [--batch 32]
       [--repeats 5] [--threads 2] [--kernel numpy compiled]

Poses are a realistic scanning jitter around the nominal view (tilts up to ±15°, offsets ±10 mm,
forces 3-20 N), so the organ windows and coupling vary from frame to frame. Reports, in frames per
second, the best and the median of ``--repeats`` timed passes, in wall-clock time and in CPU time
of this process (all its threads, ``time.process_time``); the machine may be shared, so the best
pass is the least disturbed one. "Fastest frame" is the shortest single-frame render of all
passes (wall clock, batch of one): what a frame costs when nothing else takes the core.

``--kernel`` names the renderer paths to time (default: both, ``numpy`` the numpy/OpenCV reference
and ``compiled`` the numba kernels); with several, each pass runs them one after the other, so
they see the same load. The compiled simulator's construction time (loading, or the first time
on a machine compiling, the kernels, and its warm-up frame) is printed, not timed in the passes.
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
from drake_us.ultrasound import kernel as _kernel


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
    ap.add_argument("--kernel", nargs="+", choices=("numpy", "compiled"),
                    default=["numpy", "compiled"], help="renderer paths to time (default: both)")
    args = ap.parse_args()
    if min(args.frames, args.batch, args.repeats) < 1:
        ap.error("--frames, --batch and --repeats must be >= 1")
    load = os.getloadavg()
    patient = make_patient(args.volunteer)
    sims, setup = {}, {}
    for k in args.kernel:
        t0, c0 = time.perf_counter(), time.process_time()
        sims[k] = UltrasoundSimulator(patient, threads=args.threads, kernel=k)
        setup[k] = (time.perf_counter() - t0, time.process_time() - c0)
    q, p, f = poses(args.frames)
    for sim in sims.values():
        sim.render(q[0], p[0], f[0])  # warm-up (scatterer tile, frame buffers)
        sim.render_batch(q[:2], p[:2], f[:2])  # and the worker threads' buffers

    stats = {k: {"single": [], "batched": [], "single_cpu": [], "batched_cpu": [],
                 "fastest": np.inf} for k in sims}
    for _ in range(args.repeats):
        for k, sim in sims.items():
            st = stats[k]
            t0, c0 = time.perf_counter(), time.process_time()
            for i in range(args.frames):
                t = time.perf_counter()
                sim.render(q[i], p[i], f[i])
                st["fastest"] = min(st["fastest"], time.perf_counter() - t)
            st["single"].append(args.frames / (time.perf_counter() - t0))
            st["single_cpu"].append(args.frames / (time.process_time() - c0))
            t0, c0 = time.perf_counter(), time.process_time()
            for s in range(0, args.frames, args.batch):
                sim.render_batch(q[s:s + args.batch], p[s:s + args.batch],
                                 f[s:s + args.batch])
            st["batched"].append(args.frames / (time.perf_counter() - t0))
            st["batched_cpu"].append(args.frames / (time.process_time() - c0))
    sim = next(iter(sims.values()))
    print(f"machine: {_model_name()}, {os.cpu_count()} CPUs, python {platform.python_version()}, "
          f"numpy {np.__version__}, opencv {cv2.__version__} ({cv2.getNumThreads()} threads)"
          + (f", numba {_kernel.numba.__version__}" if _kernel.AVAILABLE else ", no numba"))
    print(f"volunteer {args.volunteer}, {args.frames} frames x {args.repeats} passes, image "
          f"224x224, {sim.probe.elements} lines x {sim.probe.samples_per_line} samples, "
          f"render_batch on {sim.threads} thread(s)")
    print(f"load average (1 min) before: {load[0]:.2f}, after: {os.getloadavg()[0]:.2f}; the "
          "wall-clock figures count other processes' use of the cores, the CPU-time figures "
          "(frames per CPU-second of this process, all its threads) much less so")
    for k, st in stats.items():
        print(f"[{k}] construction (incl. kernel load/compile and a warm-up frame): "
              f"{setup[k][0]:.2f} s wall, {setup[k][1]:.2f} s CPU")
        print(f"[{k}] batch of 1 : wall best {max(st['single']):7.1f} fps, median "
              f"{np.median(st['single']):7.1f} fps; CPU-time best {max(st['single_cpu']):7.1f} "
              f"fps, median {np.median(st['single_cpu']):7.1f} fps")
        print(f"[{k}] batch of {args.batch:<2d}: wall best {max(st['batched']):7.1f} fps, "
              f"median {np.median(st['batched']):7.1f} fps; CPU-time best "
              f"{max(st['batched_cpu']):7.1f} fps, median {np.median(st['batched_cpu']):7.1f} fps")
        print(f"[{k}] fastest frame (batch of 1, wall): {st['fastest'] * 1e3:.2f} ms = "
              f"{1.0 / st['fastest']:.0f} fps")


if __name__ == "__main__":
    main()
