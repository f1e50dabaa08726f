"""Start-up of ``sims/run_scan.py``: from launching the process to the first simulated step.

Launches ``python sims/run_scan.py --volunteer 13 --headless --no-meshcat --no-video
--duration 1`` (the shipped model, ``systems/sim.yaml``) ``--repeats`` times and reads
``ready_unix_s`` from each run's ``metrics.json`` (the wall clock right after
``Simulator.Initialize``: the diagram built, the model loaded, the first image rendered and
encoded). Start-up = ready − launch. With ``--profile`` one more run under ``-X importtime``
and ``cProfile`` breaks the time down: imports by top-level package, then the largest
cumulative functions until the first step. Target (issue 15): ≤ 2 s.

    .venv/bin/python benchmarks/bench_startup.py [--repeats 5] [--profile] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import statistics
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / "sims" / "run_scan.py"
ARGS = ["--volunteer", "13", "--headless", "--no-meshcat", "--no-video", "--duration", "1",
        "--quiet"]


def one_run(extra_python: list[str] | None = None, quiet: bool = True) -> tuple[float, str]:
    """(start-up s, stderr) of one launch."""
    with tempfile.TemporaryDirectory() as out:
        t0 = time.time()
        proc = subprocess.run([sys.executable, *(extra_python or []), str(SCRIPT),
                               *(ARGS if quiet else ARGS[:-1]), "--out", out],
                              cwd=REPO, capture_output=True, text=True,
                              env={**os.environ, "MPLBACKEND": "Agg"})
        if proc.returncode != 0:
            raise SystemExit(f"bench_startup: run_scan.py failed (rc {proc.returncode}):\n"
                             f"{proc.stderr[-2000:]}")
        m = json.loads((Path(out) / "metrics.json").read_text())
        return m["ready_unix_s"] - t0, proc.stderr


def import_table(stderr: str, top: int = 12) -> list[tuple[str, float]]:
    """Import time (s) of each top-level package (the sum of its modules' own times), from the
    ``-X importtime`` lines printed before the first progress line (start-up, not plots)."""
    per = defaultdict(float)
    for line in stderr.splitlines():
        if line.startswith("t="):
            break
        m = re.match(r"import time:\s+(\d+) \|\s+\d+ \|\s*(\S+)", line)
        if m:
            per[m.group(2).split(".")[0]] += int(m.group(1)) * 1e-6
    return sorted(per.items(), key=lambda kv: -kv[1])[:top]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--profile", action="store_true")
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    one_run()  # warm the file cache
    times = [one_run()[0] for _ in range(a.repeats)]
    res = {"command": "benchmarks/bench_startup.py " + " ".join(sys.argv[1:]),
           "machine": f"{platform.machine()} {os.cpu_count()} CPU(s), {platform.system()}",
           "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
           "load_average": os.getloadavg()[0], "startup_s": times,
           "startup_median_s": statistics.median(times), "target_s": 2.0}
    print(f"start-up to the first step: median {res['startup_median_s']:.2f} s "
          f"(runs {', '.join(f'{t:.2f}' for t in times)}; load {res['load_average']:.1f}; "
          "target 2 s)")
    if a.profile:
        _, err = one_run(["-X", "importtime"], quiet=False)
        res["imports_s"] = dict(import_table(err))
        print("import time by top-level package (s, own time of its modules, -X importtime):")
        for name, s in res["imports_s"].items():
            print(f"  {name:<24s} {s:6.2f}")
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=1) + "\n")


if __name__ == "__main__":
    main()
