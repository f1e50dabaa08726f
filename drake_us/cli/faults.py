"""``drake-us faults``: the fault campaign (``drake_us.faults.campaign``), or one replayed run.

    drake-us faults --runs 100 --seed 0 --workers 2 --out runs/faults
    drake-us faults --replay runs/faults/violations/run_017.yaml
"""

from __future__ import annotations

import json
import shlex
from pathlib import Path

from drake_us.cli import CliError
from drake_us.cli.dataset import parse_ids
from drake_us.engine import EngineError
from drake_us.faults.campaign import (
    CampaignError,
    CampaignOptions,
    run_campaign,
    run_scenario,
)
from drake_us.station import ScenarioError, load_scenario


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "faults", help="fault campaign: random fault combinations, max TRUE contact force, "
                       "detection latencies (docs/reliability.md)")
    p.add_argument("--runs", type=int, default=100, help="number of runs (100)")
    p.add_argument("--seed", type=int, default=0, help="campaign seed (0); run i is drawn "
                   "from (seed, i) alone")
    p.add_argument("--workers", type=int, default=None,
                   help="worker processes (default: the CPU count; 1: in this process)")
    p.add_argument("--out", default="runs/faults", help="output directory (runs/faults)")
    p.add_argument("--scenario", default="faults",
                   help="campaign scenario file or shipped name (faults)")
    p.add_argument("--scenario_text", default="{}", help="YAML snippet merged over it")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario field (repeatable)")
    p.add_argument("--model", default=None, help="skill model directory (default: the "
                   "scenario's skill.model; empty there: the shipped model)")
    p.add_argument("--kinds", default=None,
                   help="comma-separated fault kinds to draw from (default: all)")
    p.add_argument("--max-faults", type=int, default=3, help="faults per run at most (3)")
    p.add_argument("--volunteers", default="1-24",
                   help="volunteer ids to draw from (1-24)")
    p.add_argument("--placements", choices=("random", "nominal"), default="random",
                   help="start placements: random (run i from placement case i+1 of the "
                        "examination benchmark, drawn from the seed; default) or nominal")
    p.add_argument("--replay", default=None, metavar="SCENARIO_YAML",
                   help="run one scenario (a reproducer from violations/) and print its "
                        "figures instead of a campaign")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.set_defaults(func=_run)


def _replay(args) -> int:
    try:
        scenario = load_scenario(args.replay, scenario_text=args.scenario_text,
                                 overrides=args.overrides)
    except ScenarioError as e:
        raise CliError(" ".join(str(e).split())) from None
    if args.model:
        scenario.skill.model = args.model
    m = run_scenario(scenario)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"replay_{Path(args.replay).stem}.json"
    path.write_text(json.dumps(m, indent=1, default=str) + "\n")
    print(f"replay {args.replay}: max true force {m['max_true_force_N']:.2f} N (limit "
          f"{m['force_limit_N']:.0f} N){' VIOLATION' if m['violation'] else ''}; ")
    for f in m["faults"]:
        det = ("–" if f["expected"] is None else
               f"{f['reported'] or 'not reported'}"
               + (f" after {f['latency_s'] * 1e3:.0f} ms" if f["latency_s"] is not None else ""))
        print(f"  {f['kind']} at {f['start_s']:.2f} s: {det}")
    print(f"  figures: {path}")
    return 0


def _run(args) -> int:
    if args.replay:
        return _replay(args)
    kinds = [k.strip() for k in args.kinds.split(",")] if args.kinds else None
    opts = CampaignOptions(
        runs=args.runs, seed=args.seed, workers=args.workers, out_dir=args.out,
        scenario=args.scenario, scenario_text=args.scenario_text, overrides=args.overrides,
        model_dir=args.model, max_faults=args.max_faults,
        volunteers=list(parse_ids(args.volunteers)),
        placements=args.placements, progress=not args.quiet,
        **({"kinds": kinds} if kinds else {}))
    parts = [f"--runs {args.runs}", f"--seed {args.seed}"]
    parts += [f"--workers {args.workers}"] if args.workers else []
    parts += [f"--out {shlex.quote(args.out)}"]
    parts += [f"--scenario {shlex.quote(args.scenario)}"] if args.scenario != "faults" else []
    parts += [f"--set {shlex.quote(o)}" for o in args.overrides]
    parts += [f"--kinds {args.kinds}"] if args.kinds else []
    parts += ["--placements nominal"] if args.placements == "nominal" else []
    parts += [f"--model {shlex.quote(args.model)}"] if args.model else []
    command = "drake-us faults " + " ".join(parts)
    try:
        res = run_campaign(opts, command=command)
    except (CampaignError, EngineError) as e:
        raise CliError(" ".join(str(e).split())) from None
    s = res["summary"]
    limit = res["runs"][0]["force_limit_N"]
    print(f"faults: {s['violations']} of {s['runs']} runs above the {limit:.0f} N limit (max true "
          f"force {s['max_true_force_N']:.2f} N); {s['detected_in_bound']} of "
          f"{s['detectable_faults']} detectable faults reported within their bound")
    print(f"  results: {res['files']['markdown']}, {res['files']['json']}")
    return 0
