#!/usr/bin/env python
"""Closed-loop scan benchmark: realtime factor and the scan targets over volunteers.

    .venv/bin/python benchmarks/bench_scan.py --volunteers 13
    .venv/bin/python benchmarks/bench_scan.py --model DIR --volunteers all --duration 60 \
        [--workers N] [--address local-dask|tcp://HOST:8786]

Runs ``drake_us.scan.run.run_scan`` headless for each volunteer (Meshcat and video off unless
asked: they are outputs, not the loop) and prints one row per volunteer plus a summary against
the issue's targets: force-tracking RMSE <= 0.5 N in the scan phase, max force below the limit,
kidney visible in >= 80 % of scan frames, realtime factor >= 5 headless. The realtime factor is
given by wall clock and by process CPU time (on a shared machine the CPU figure is the
machine-independent one). ``--json FILE`` writes every run's metrics. The volunteers' scans fan
out over ``--workers`` local processes (default 1: the realtime factor is measured without
contention) or a Dask cluster (``--address``, ``drake_us.engine``); the results are the same.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("DRAKE_ALLOW_NETWORK", "lcm:meshcat")

from drake_us.engine import map_tasks  # noqa: E402
from drake_us.scan.run import ScanOptions, run_scan  # noqa: E402

TARGETS = {"force_rmse_N": 0.5, "kidney_visible_fraction": 0.8, "realtime_factor": 5.0}


def scan_metrics_of(options: ScanOptions) -> dict:
    """One volunteer's scan (a worker's task): its metrics."""
    return run_scan(options).metrics


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--model", default=None, help="default: the scenario's (the shipped model)")
    p.add_argument("--volunteers", default="13", help="comma list or 'all'")
    p.add_argument("--duration", type=float, default=60.0, help="scan phase (s)")
    p.add_argument("--scenario", default="sim")
    p.add_argument("--set", dest="overrides", action="append", default=[])
    p.add_argument("--meshcat", action="store_true", help="record Meshcat (headless HTML)")
    p.add_argument("--video", action="store_true", help="write frames.mp4")
    p.add_argument("--demos-data", default=None)
    p.add_argument("--out", default=None, help="keep the run outputs here (default: temporary)")
    p.add_argument("--json", default=None, help="write all metrics to this file")
    p.add_argument("--workers", type=int, default=1, help="local worker processes (1)")
    p.add_argument("--address", default=None, help="Dask scheduler (tcp://...) or local-dask")
    a = p.parse_args(argv)
    vols = list(range(1, 25)) if a.volunteers == "all" else [int(v) for v in
                                                            a.volunteers.split(",")]
    root = Path(a.out) if a.out else Path(tempfile.mkdtemp(prefix="bench_scan_"))
    print(f"# {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, scenario {a.scenario} "
          f"{' '.join(a.overrides)}, scan {a.duration:.0f} s, model {a.model}")
    print("vol  RTF(wall) RTF(cpu)  F-RMSE(N)  O-RMSE(deg)  maxF(N)  contact  kidney  "
          "adapted  policyFPS  faults")
    options = [ScanOptions(
        volunteer=v, duration_s=a.duration, scenario=a.scenario, overrides=a.overrides,
        model_dir=a.model, out_dir=root / f"v{v:02d}", headless=True, meshcat=a.meshcat,
        video=a.video, demos_data=a.demos_data, progress=False) for v in vols]
    rows = map_tasks(scan_metrics_of, options, workers=a.workers, address=a.address,
                     desc="scans", progress=len(options) > 1)
    for v, m in zip(vols, rows):
        print(f"{v:3d}  {m['realtime_factor']:9.2f} {m['realtime_factor_cpu']:8.2f}  "
              f"{m['force_rmse_N']:9.3f}  {m['orientation_rmse_deg']:11.2f}  "
              f"{m['max_force_N']:7.2f}  {m['contact_fraction']:7.1%}  "
              f"{m['kidney_visible_fraction']:6.1%}  {m['adapted_fraction']:7.1%}  "
              f"{m['policy_fps']:9.0f}  {','.join(m['faults']) or '-'}", flush=True)
    ok = {
        "force_rmse_N": all(m["force_rmse_N"] <= TARGETS["force_rmse_N"] for m in rows),
        "max_force_below_limit": all(m["max_force_below_limit"] for m in rows),
        "kidney_visible_fraction": all(m["kidney_visible_fraction"] >= 0.8 for m in rows),
        "realtime_factor": all(m["realtime_factor"] >= 5.0 for m in rows),
        "realtime_factor_cpu": all(m["realtime_factor_cpu"] >= 5.0 for m in rows),
    }
    print("targets met:", ", ".join(f"{k} {'yes' if v else 'NO'}" for k, v in ok.items()))
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=2, default=str) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
