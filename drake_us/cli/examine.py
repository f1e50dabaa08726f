"""``drake-us examine``: the examination benchmark (docs/examination.md).

    drake-us examine --preset quick --policies hold,skill,expert --out runs/examine
    drake-us examine --preset tiny --out runs/examine-tiny                    # CI
    drake-us examine --preset full --workers 16 --address tcp://HOST:8786 --out runs/full

Episodes (volunteer × placement × policy) run in the Drake loop, fanned out over local worker
processes (``--workers``) or a Dask cluster (``--address``); each is seeded from ``--seed``, the
volunteer and the placement case, so the results do not depend on how they ran. Outputs in OUT:
``results.json`` (every episode, the aggregate rows, command, machine, date), ``table.md``,
``traces.npz`` (per-frame arrays of the pictures) and the pictures ``best_frames.png``,
``angle_force.png``, ``coverage.png``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

from drake_us.cli import CliError
from drake_us.cli.args import int_list
from drake_us.engine import EngineError
from drake_us.examination.benchmark import (
    PRESETS,
    BenchmarkError,
    make_plan,
    results_document,
    run_benchmark,
    write_json,
)
from drake_us.examination.pictures import draw_pictures, save_traces
from drake_us.scan.run import POLICIES


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("examine", help="examination benchmark: policies side by side on "
                       "volunteer x placement episodes", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", default="quick",
                   help=f"episode set: {', '.join(PRESETS)} (quick)")
    p.add_argument("--policies", default=None,
                   help=f"comma-separated, from {', '.join(POLICIES)} (default: the preset's)")
    p.add_argument("--out", type=Path, required=True, help="output directory")
    p.add_argument("--workers", type=int, default=1,
                   help="worker processes (1: in this process; default 1)")
    p.add_argument("--address", default=None,
                   help="'local-dask' or tcp://HOST:PORT of a dask scheduler (default: local "
                        "processes)")
    p.add_argument("--seed", type=int, default=0, help="placement and episode seed (0)")
    p.add_argument("--volunteers", type=int_list, default=None,
                   help="comma-separated volunteer ids (default: the preset's)")
    p.add_argument("--cases", type=int_list, default=None,
                   help="comma-separated placement cases, 0 = nominal (default: the preset's)")
    p.add_argument("--scan-s", type=float, default=None,
                   help="scan-phase length in seconds (default: the preset's)")
    p.add_argument("--model", default=None, help="skill model directory (default: shipped)")
    p.add_argument("--models", type=_named_dirs, default=None, metavar="NAME=DIR[,...]",
                   help="named model directories: policy skill:NAME (or mc:NAME) runs that "
                        "model, so several models sit side by side in one run")
    p.add_argument("--demos-data", default=None,
                   help="demonstrations for the w distance and the pictures (default "
                        "data/benchmark.h5 if present)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="scenario override for every episode (repeatable), e.g. "
                        "controller.supervisor.max_tilt_deg=40")
    p.add_argument("--no-pictures", action="store_true", help="no pictures, no traces.npz")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.set_defaults(func=run)


def _named_dirs(s: str) -> dict[str, str]:
    out: dict[str, str] = {}
    for part in (x.strip() for x in s.split(",") if x.strip()):
        name, sep, d = part.partition("=")
        if not sep or not name.strip() or not d.strip():
            raise argparse.ArgumentTypeError(f"expected NAME=DIR[,NAME=DIR...], got {part!r}")
        if name.strip() in out:
            raise argparse.ArgumentTypeError(f"model name {name.strip()!r} given twice")
        out[name.strip()] = d.strip()
    return out


def run(args: argparse.Namespace) -> int:
    os.environ.setdefault("DRAKE_ALLOW_NETWORK", "lcm:meshcat")
    out: Path = args.out
    if out.exists() and not out.is_dir():
        raise CliError(f"--out {out}: exists and is not a directory")
    if args.workers < 1:
        raise CliError(f"--workers must be >= 1, got {args.workers}")
    log = (lambda msg: None) if args.quiet else (
        lambda msg: print(f"drake-us examine: {msg}", file=sys.stderr, flush=True))
    policies = None if args.policies is None else args.policies.split(",")
    try:
        plan = make_plan(args.preset, policies=policies, seed=args.seed,
                         volunteers=args.volunteers, cases=args.cases, scan_s=args.scan_s,
                         model_dir=args.model, demos_data=args.demos_data,
                         trace=not args.no_pictures, models=args.models,
                         overrides=args.overrides)
    except BenchmarkError as e:
        raise CliError(str(e)) from None
    n = len(plan.episodes)
    redraws = sum(len(u) for u in plan.unreachable.values())
    log(f"preset {plan.preset.name}: {len(plan.preset.volunteers)} volunteer(s) x "
        f"{len(plan.preset.cases)} placement(s) x {len(plan.preset.policies)} polic"
        f"{'y' if len(plan.preset.policies) == 1 else 'ies'} = {n} episodes, "
        f"{plan.preset.scan_s:g} s scans; {redraws} unreachable placement(s) redrawn")
    t0 = time.perf_counter()

    def progress(done: int) -> None:
        wall = time.perf_counter() - t0
        log(f"{done}/{n} episodes done, {wall:.0f} s, {3600 * done / max(wall, 1e-9):.0f} "
            "episodes per hour")

    try:
        results = run_benchmark(plan, workers=args.workers, address=args.address,
                                progress=progress)
    except (BenchmarkError, EngineError) as e:
        raise CliError(str(e)) from None
    except RuntimeError as e:
        cause = e.__cause__
        if isinstance(cause, BenchmarkError):
            raise CliError(str(cause)) from None
        raise
    wall = time.perf_counter() - t0
    out.mkdir(parents=True, exist_ok=True)
    command = " ".join(["drake-us", *sys.argv[1:]]) if "examine" in sys.argv else \
        "drake-us examine " + " ".join(f"--{k.replace('_', '-')} {v}" for k, v in
                                       vars(args).items() if k != "func" and v is not None)
    doc = results_document(plan, results, command=command, wall_time_s=wall,
                           workers=args.workers, address=args.address)
    write_json(out / "results.json", doc)
    (out / "table.md").write_text(f"{doc['table']}\n{command}; {doc['machine']['platform']}, "
                                  f"{doc['machine']['cpus']} CPUs; {doc['date_utc']}; "
                                  f"{n} episodes in {wall:.0f} s\n")
    if not args.no_pictures:
        save_traces(out / "traces.npz", results)
        for path in draw_pictures(out, results, plan.episodes[0].demos_data if n else None):
            log(f"picture {path}")
    print(doc["table"])
    log(f"{n} episodes in {wall:.0f} s ({doc['episodes_per_hour']:.0f} per hour) -> {out}")
    return 0
