"""Per-tick cost of the scan controller: everything ``ScanController`` does every 10 ms.

``ScanControllerCore.tick`` (target filter, supervisor, MPC with its QP) on the project's iiwa 14
against the kinematic contact-spring plant (``tests/control_fixtures.py``): approach, align, then
a policy-like target stream (orientation and force changing at 10 Hz, within ±20° and 6–20 N) on
a breathing surface. Reports the CPU time of each tick (``time.thread_time``: insensitive to other
processes on a loaded machine) and the wall time, median / p90 / p99 / max in milliseconds.
Targets (issue 15): median ≤ 0.4 ms, p99 ≤ 1 ms.

    .venv/bin/python benchmarks/bench_tick.py [--ticks 3000] [--json out.json] [--profile]
"""

from __future__ import annotations

import argparse
import cProfile
import json
import os
import platform
import pstats
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))  # the test fixtures (tests/control_fixtures.py)

from drake_us.control.config import ScanControllerConfig  # noqa: E402
from drake_us.control.scan_tick import ScanControllerCore, TickInputs  # noqa: E402
from drake_us.control.supervisor import Phase  # noqa: E402
from drake_us.geometry import from_drake_rotation, quat_from_axis_angle  # noqa: E402
from tests.control_fixtures import (  # noqa: E402
    KinematicContactSim,
    load_iiwa14_probe,
    solve_probe_pose_ik,
)


def run(ticks: int, seed: int = 0, profile: bool = False) -> dict:
    arm = load_iiwa14_probe()
    q0 = solve_probe_pose_ik(arm, np.array([0.0, 0.0, -0.004]))
    cfg = ScanControllerConfig()
    cfg.supervisor.align_duration = 1.0
    core = ScanControllerCore(arm.plant, arm.X_WS, q0, cfg)
    sim = KinematicContactSim(arm, q0, stiffness=1200.0, damping=10.0, noise_std=0.05, seed=seed,
                              surface=lambda t: 0.003 * np.sin(2 * np.pi * 0.25 * t))
    rng = np.random.default_rng(seed)
    x = core.initial_state()
    q, v, w = sim.q, sim.v, sim.measure()
    target, fz_t, stamp = np.array([1.0, 0.0, 0.0, 0.0]), 10.0, 0.0
    cpu, wall, phases = [], [], []
    prof = cProfile.Profile() if profile else None
    warmup = 50
    for i in range(ticks + warmup):
        t = i * cfg.period_s
        if i % 10 == 0:  # a new policy prediction at 10 Hz
            stamp = t
            if core.phase(x) == Phase.SCAN:
                axis = rng.normal(size=3)
                axis[2] *= 0.3
                target = quat_from_axis_angle(axis, np.radians(rng.uniform(0, 20)))
                fz_t = float(rng.uniform(6, 20))
        # the station's probe.pose_S (measured orientation), as ScanController receives it
        q_SP = from_drake_rotation(sim.probe_pose_S().rotation())
        inp = TickInputs(t=t, q=q, v=v, wrench_T=w, q_SP_target=target, fz_target=fz_t,
                         target_stamp_s=stamp, q_SP_measured=q_SP)
        if prof is not None and i >= warmup:
            prof.enable()
        c0, w0 = time.thread_time(), time.perf_counter()
        x, _ = core.tick(x, inp)
        c1, w1 = time.thread_time(), time.perf_counter()
        if prof is not None:
            prof.disable()
        if i >= warmup:
            cpu.append(c1 - c0)
            wall.append(w1 - w0)
            phases.append(core.phase(x).name)
        q, v, w = sim.step(x[core.layout["q_cmd"]])

    def stats(a):
        a = np.asarray(a) * 1e3
        return {"median_ms": float(np.median(a)), "p90_ms": float(np.percentile(a, 90)),
                "p99_ms": float(np.percentile(a, 99)), "max_ms": float(a.max())}

    out = {
        "ticks": ticks, "cpu": stats(cpu), "wall": stats(wall),
        "phases": {p: phases.count(p) for p in sorted(set(phases))},
        "machine": f"{platform.machine()} {os.cpu_count()} CPUs, Python {sys.version.split()[0]}",
        "load_average": os.getloadavg()[0],
        "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime()),
    }
    if prof is not None:
        stats_ = pstats.Stats(prof).sort_stats("tottime")
        stats_.print_stats(25)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--ticks", type=int, default=3000)
    p.add_argument("--json", type=Path, default=None)
    p.add_argument("--profile", action="store_true", help="print the 25 costliest functions")
    a = p.parse_args(argv)
    r = run(a.ticks, profile=a.profile)
    print(f"controller tick, {r['ticks']} ticks ({r['phases']}): CPU median "
          f"{r['cpu']['median_ms']:.3f} ms, p90 {r['cpu']['p90_ms']:.3f} ms, p99 "
          f"{r['cpu']['p99_ms']:.3f} ms; wall median {r['wall']['median_ms']:.3f} ms, p99 "
          f"{r['wall']['p99_ms']:.3f} ms (load {r['load_average']:.1f})")
    if a.json is not None:
        a.json.write_text(json.dumps(r, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
