"""``drake-us dagger``: interactive imitation (DAgger) with the expert in the Drake loop.

    drake-us dagger --model runs/skills/rel4 --data runs/data/placements.h5 \\
        --out runs/dagger --rounds 2 --episodes 8

Round r runs the round r-1 skill (round 0: --model, a relative-target model) in closed loop
from varied placements of the split's training volunteers with the synthetic sonographer as a
shadow: at each policy tick it says what it would command (it reads the label map; the skill
never does). Those ticks become relative nodes (the image feature seen, the rotation to the
expert's orientation H later in the probe frame, its force then) and the GMM is refitted on the
demonstrations' nodes plus all DAgger nodes so far; the encoder stays. Writes OUT/round{r}
(model directories for drake-us examine --model), OUT/nodes.npz and OUT/dagger.json
(docs/examination.md, "DAgger").
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

from drake_us.cli import CliError
from drake_us.demos.dataset import DatasetError
from drake_us.engine import EngineError
from drake_us.examination.dagger import DaggerConfig, run_dagger
from drake_us.skills import ModelLoadError
from drake_us.skills.dagger import DaggerError
from drake_us.skills.training import TrainingError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("dagger", help="DAgger: refit a relative skill on expert labels of the "
                       "states it reaches in the Drake loop", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", required=True, type=Path,
                   help="relative-target skill model directory (round 0)")
    p.add_argument("--data", required=True, type=Path,
                   help="demonstration data set the model was trained on (HDF5)")
    p.add_argument("--split", default="inter-patient",
                   help="task whose training demos and volunteers are used (inter-patient)")
    p.add_argument("--out", required=True, type=Path, help="output directory")
    p.add_argument("--rounds", type=int, default=1, help="DAgger rounds (1)")
    p.add_argument("--episodes", type=int, default=8, help="collection episodes per round (8)")
    p.add_argument("--scan-s", type=float, default=20.0, help="scan phase per episode, s (20)")
    p.add_argument("--align-s", type=float, default=2.0, help="alignment per episode, s (2)")
    p.add_argument("--scenario", default="ci", help="station scenario (ci, as the quick preset)")
    p.add_argument("--dagger-fraction", type=float, default=0.25,
                   help="least share of DAgger nodes in each refit (0.25)")
    p.add_argument("--max-angle", type=float, default=90.0,
                   help="drop DAgger nodes rotating more than this, deg (90)")
    p.add_argument("--seed", type=int, default=0, help="episode draws (0)")
    p.add_argument("--workers", type=int, default=1, help="worker processes (1)")
    p.add_argument("--resume", action="store_true",
                   help="continue the run in --out (same --model, --data, --split) up to "
                        "--rounds rounds in all")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    os.environ.setdefault("DRAKE_ALLOW_NETWORK", "lcm:meshcat")
    if not args.model.is_dir():
        raise CliError(f"--model {args.model}: no such model directory")
    if not args.data.is_file():
        raise CliError(f"--data {args.data}: no such file")
    if args.out.exists() and not args.out.is_dir():
        raise CliError(f"--out {args.out}: exists and is not a directory")
    if not args.resume and (args.out / "dagger.json").exists():
        raise CliError(f"--out {args.out}: holds a DAgger run (use --resume or another --out)")
    if args.workers < 1:
        raise CliError(f"--workers must be >= 1, got {args.workers}")
    if args.seed < 0:
        raise CliError(f"--seed must be >= 0, got {args.seed}")
    if not (args.max_angle > 0):
        raise CliError(f"--max-angle must be > 0 deg, got {args.max_angle}")
    try:
        cfg = DaggerConfig(rounds=args.rounds, episodes_per_round=args.episodes, seed=args.seed,
                           scan_s=args.scan_s, align_s=args.align_s, scenario=args.scenario,
                           dagger_fraction=args.dagger_fraction, max_angle_deg=args.max_angle)
        doc = run_dagger(args.model, args.data, args.out, split=args.split, cfg=cfg,
                         workers=args.workers, resume=args.resume)
    except (DaggerError, ModelLoadError, DatasetError, TrainingError, EngineError) as e:
        raise CliError(str(e)) from None
    last = doc["rounds"][-1]
    print(json.dumps({"out": str(args.out), "final_model": last["model"],
                      "rounds": [{k: r[k] for k in ("round", "long_axis_collection",
                                                    "nodes_dagger_total", "fit_nodes_demo",
                                                    "fit_nodes_dagger")} for r in doc["rounds"]],
                      "seconds_total": round(doc["seconds_total"], 1)}, indent=2))
    return 0
