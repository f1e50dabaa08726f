"""Where the CPU time of a closed-loop scan goes: the Python systems, timed without a profiler.

Runs ``sims/run_scan.py``'s scan (``drake_us.scan.run.main``; volunteer 13, headless, with video
unless ``--no-video``) with each Python system's per-tick method wrapped in a ``time.thread_time``
timer (exclusive: a system's time excludes the wrapped systems it evaluates, e.g. the probe pose
computed when the controller reads its input). What is not in a wrapped method is Drake's C++
(the plant's discrete step with hydroelastic contact, the framework, the loggers) and the
interpreter's glue around the calls. Prints a Markdown table: calls, CPU seconds, share of the
simulation's CPU time (``metrics.json``'s ``cpu_time_s``), µs per call.

    .venv/bin/python benchmarks/profile_scan.py [--duration 15] [--out runs/profile_scan]

cProfile inflates Python against C++ (2–3× here); this wrapper costs ~1 µs per call.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("DRAKE_ALLOW_NETWORK", "lcm:meshcat")

#: (module, class, method, row label): the methods timed.
TIMED = (
    ("drake_us.control.scan_tick", "ScanControllerCore", "tick",
     "controller: tick (ScanControllerCore)"),
    ("drake_us.systems.controller", "ScanController", "_update",
     "controller: Drake wrapper (ports, state)"),
    ("drake_us.systems.controller", "ScanController", "_out", "controller: output callbacks"),
    ("drake_us.systems.ft_sensor", "FtSensor", "_update", "F/T sensor update"),
    ("drake_us.systems.ft_sensor", "FtSensor", "_out_true", "F/T sensor true-wrench output"),
    ("drake_us.systems.ft_sensor", "FtSensor", "_out_sample", "F/T sensor sample output"),
    ("drake_us.systems.frame_pose", "RelativeFramePose", "_calc", "probe pose"),
    ("drake_us.systems.ultrasound_probe", "UltrasoundProbe", "_render",
     "ultrasound renderer (10 Hz)"),
    ("drake_us.systems.skills", "MaeEncoderSystem", "_update", "encoder (10 Hz)"),
    ("drake_us.systems.skills", "SkillPolicySystem", "_update", "policy (10 Hz)"),
    ("drake_us.systems.skills", "SkillPolicySystem", "_out", "policy outputs"),
    ("drake_us.scan.recording", "FrameRecorder", "_publish", "frame recorder + video (10 Hz)"),
)


def install_timers() -> dict[str, list]:
    """Wraps the ``TIMED`` methods that exist in this checkout; returns {label: [calls, s]}."""
    import importlib

    acc: dict[str, list] = collections.defaultdict(lambda: [0, 0.0])
    stack: list[float] = []

    def timed(f, label):
        def g(*args, **kwargs):
            stack.append(0.0)
            c0 = time.thread_time()
            try:
                return f(*args, **kwargs)
            finally:
                dt = time.thread_time() - c0
                child = stack.pop()
                entry = acc[label]
                entry[0] += 1
                entry[1] += dt - child
                if stack:
                    stack[-1] += dt
        return g

    for module, cls_name, method, label in TIMED:
        cls = getattr(importlib.import_module(module), cls_name)
        if method in cls.__dict__:
            setattr(cls, method, timed(cls.__dict__[method], label))
    return acc


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--volunteer", type=int, default=13)
    p.add_argument("--duration", type=float, default=15.0, help="scan duration (s)")
    p.add_argument("--out", type=Path, default=Path("runs/profile_scan"))
    p.add_argument("--no-video", action="store_true")
    a = p.parse_args(argv)
    acc = install_timers()
    from drake_us.scan.run import main as run_main

    args = ["--volunteer", str(a.volunteer), "--headless", "--no-meshcat", "--duration",
            str(a.duration), "--out", str(a.out), "--quiet"]
    args += ["--no-video"] if a.no_video else []
    rc = run_main(args, prog="profile_scan.py")
    if rc:
        return rc
    m = json.loads((a.out / "metrics.json").read_text())
    cpu = float(m["cpu_time_s"])
    print(f"simulated {m['sim_time_s']:.1f} s in {cpu:.2f} s of CPU (RTF CPU "
          f"{m['realtime_factor_cpu']:.2f}, wall {m['realtime_factor']:.2f}); load "
          f"{os.getloadavg()[0]:.1f}; {time.strftime('%Y-%m-%d %H:%M', time.gmtime())} UTC")
    print("| part | calls | CPU | share | per call |\n|---|---|---|---|---|")
    total = 0.0
    for label, (n, t) in sorted(acc.items(), key=lambda kv: -kv[1][1]):
        total += t
        print(f"| {label} | {n} | {t:.2f} s | {100 * t / cpu:.0f} % "
              f"| {1e6 * t / max(n, 1):.0f} µs |")
    rest = cpu - total
    print(f"| Drake's C++ and the rest (physics, framework, loggers, glue) | – | {rest:.2f} s "
          f"| {100 * rest / cpu:.0f} % | – |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
