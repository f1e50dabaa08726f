"""``drake-us evaluate``: the paper's five tasks, MC vs GMM, tables, boxplots, t-SNE.

    drake-us evaluate --data data/benchmark.h5 --tasks all            # -> runs/evaluate
    drake-us evaluate --data data/benchmark.h5 --tasks all --out docs/results
    drake-us evaluate --quick                  # small generated set (CI) -> runs/evaluate

Per task, models (MAE + GMM policy + MC baseline, and the state-conditioned policy) are trained
on the task's training frames only, or reused from the cache (``--models``) when data set, task
and training settings match. The cache defaults to OUT/models, or to runs/eval-models when OUT
lies inside a docs/ directory (models are not documentation). Both paths are printed.
docs/results.md describes every output.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

from drake_us.cli import CliError
from drake_us.cli.args import float_list, int_list
from drake_us.demos.dataset import DatasetError
from drake_us.evaluation import EvaluationError, run_evaluation
from drake_us.evaluation.run import make_quick_dataset
from drake_us.evaluation.settings import (
    SettingsError,
    full_settings,
    quick_settings,
    with_overrides,
)
from drake_us.skills import recipe
from drake_us.skills.mae import MaeConfigError
from drake_us.skills.mc import OBJECTIVES
from drake_us.skills.patches import FIXED_METHODS
from drake_us.skills.training import MaeTrainConfig, TrainingError

DEFAULT_OUT = Path("runs/evaluate")
DOCS_MODELS = Path("runs/eval-models")


def default_models_dir(out: Path) -> Path:
    """OUT/models, unless OUT lies inside a ``docs`` directory: then runs/eval-models."""
    return DOCS_MODELS if "docs" in out.resolve().parts else out / "models"


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("evaluate", help="five-task evaluation: MC vs GMM tables, boxplots, t-SNE",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", type=Path, default=None,
                   help="demonstration data set (HDF5); with --quick default OUT/quick.h5, "
                        "generated if missing")
    p.add_argument("--tasks", default="all",
                   help="'all' or comma-separated task names (intra-patient, inter-patient, "
                        "inter-gender, inter-age, inter-bmi)")
    p.add_argument("--out", type=Path, default=DEFAULT_OUT,
                   help=f"output directory (default {DEFAULT_OUT})")
    p.add_argument("--models", type=Path, default=None,
                   help=f"model cache directory (default OUT/models; {DOCS_MODELS} when OUT is "
                        "inside docs/)")
    p.add_argument("--quick", action="store_true",
                   help="small generated set, small training, N in 50,200,1000 (CI)")
    p.add_argument("--retrain", action="store_true", help="ignore cached models")
    p.add_argument("--threads", type=int, default=None,
                   help="torch intra-op threads for training and batched features")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    g = p.add_argument_group("training (overrides the preset; part of the cache key)")
    g.add_argument("--seed", type=int, default=None, help="training seed")
    g.add_argument("--epochs", type=int, default=None, help="MAE epochs")
    g.add_argument("--mae-max-images", type=int, default=None,
                   help="MAE trains on at most this many evenly spaced training frames")
    g.add_argument("--components", type=int, default=None, help="GMM K (paper: 16)")
    g.add_argument("--n-init", type=int, default=None, help="GMM EM restarts")
    g.add_argument("--reg-covar", type=float, default=None, help="GMM covariance floor")
    g.add_argument("--state-components", type=int, default=None,
                   help="K of the state-conditioned policy")
    g.add_argument("--mc-epochs", type=int, default=None, help="MC scorer epochs")
    g.add_argument("--mc-objective", choices=OBJECTIVES, default=None,
                   help=f"MC scorer training (default {recipe.MC_OBJECTIVE}; docs/skills.md)")
    g.add_argument("--width", type=int, default=None, help="MAE encoder width")
    g.add_argument("--depth", type=int, default=None, help="MAE encoder blocks")
    g.add_argument("--feature", default=None,
                   help="how the 40-D feature is read from the tokens: readout, prenorm, "
                        "postnorm, decoder_embed (channel sums), linear (one learned linear "
                        "map of all 40 normed tokens)")
    g.add_argument("--aux-weight", type=float, default=None,
                   help="weight of the auxiliary w head while training the MAE (0: pure MAE)")
    g.add_argument("--train-mask", default=None,
                   help="visible patches while training: random (paper) or fixed")
    g.add_argument("--augment", type=float, default=None, help="gain jitter amplitude")
    g.add_argument("--aux-pose-weight", type=float, default=None,
                   help="weight of the quaternion against the wrench in the auxiliary loss")
    g.add_argument("--fixed-patches", choices=FIXED_METHODS, default=None,
                   help=f"how the 40 inference patches are chosen (default "
                        f"{recipe.FIXED_PATCHES})")
    g = p.add_argument_group("measurement")
    g.add_argument("--mc-samples", type=int_list, default=None,
                   help="MC N values (default 50,100,200,500,1000,2000,5000,10000)")
    g.add_argument("--sigmas", type=float_list, default=None, help="m of the GMM rows (1,2,3)")
    g.add_argument("--fps-frames", type=int, default=None, help="frames timed per method")
    g.add_argument("--mc-fps-budget", type=int, default=None,
                   help="MC timing frames = max(min, budget // N), at most --fps-frames")
    g.add_argument("--eval-frames", type=int, default=None,
                   help="every method's errors on the same at most this many evenly spaced "
                        "test frames (0: all; default 2000)")
    g.add_argument("--no-knn", action="store_true",
                   help="skip the k-NN references (pixels, features)")
    g.add_argument("--tsne-nodes", type=int, default=None, help="nodes in tsne.png (0: none)")
    g.add_argument("--no-state", action="store_true",
                   help="skip the state-conditioned policy (beyond the paper)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import torch


    if args.threads is not None:
        if args.threads < 1:
            raise CliError(f"--threads must be >= 1, got {args.threads}")
        torch.set_num_threads(args.threads)
    if args.out.exists() and not args.out.is_dir():
        raise CliError(f"--out {args.out}: exists and is not a directory")
    tasks = [t.strip() for t in args.tasks.split(",") if t.strip()]
    train, measure = quick_settings() if args.quick else full_settings()
    try:
        mt = train.mae_train
        if args.epochs is not None or args.seed is not None:
            mt = MaeTrainConfig(**{**mt.to_dict(),
                                   **({"epochs": args.epochs} if args.epochs is not None else {}),
                                   **({"seed": args.seed} if args.seed is not None else {})})
        mae_over = {k: v for k, v in (("embed_dim", args.width), ("depth", args.depth),
                                      ("feature", args.feature),
                                      ("aux_weight", args.aux_weight),
                                      ("train_mask", args.train_mask),
                                      ("augment", args.augment),
                                      ("aux_pose_weight", args.aux_pose_weight))
                    if v is not None}
        mae = replace(train.mae, **mae_over) if mae_over else None
        ef = args.eval_frames
        train, measure = with_overrides(
            train, measure, mae=mae, mae_train=mt, mae_max_images=args.mae_max_images,
            components=args.components, n_init=args.n_init, reg_covar=args.reg_covar,
            fixed_patches=args.fixed_patches,
            state_components=args.state_components, mc_epochs=args.mc_epochs,
            mc_objective=args.mc_objective,
            mc_samples=args.mc_samples, sigmas=args.sigmas, fps_frames=args.fps_frames,
            mc_fps_budget=args.mc_fps_budget, tsne_nodes=args.tsne_nodes,
            state_variant=False if args.no_state else None,
            knn=False if args.no_knn else None)
        if ef is not None:  # 0 means every test frame (None in the settings)
            if ef < 0:
                raise SettingsError(f"--eval-frames must be >= 0, got {ef}")
            measure = replace(measure, eval_frames=ef if ef > 0 else None)
    except (SettingsError, TrainingError, MaeConfigError, TypeError) as e:
        raise CliError(str(e)) from None
    data = args.data
    progress = not args.no_progress
    if args.quick and data is None:
        data = args.out / "quick.h5"
        print(f"drake-us evaluate: quick data set {data} (generated once, then cached)",
              file=sys.stderr)
        make_quick_dataset(data, progress=progress)
    if data is None:
        raise CliError("--data is required (or use --quick)")
    if not data.is_file():
        raise CliError(f"--data {data}: no such file")
    command = " ".join(["drake-us", *sys.argv[1:]]) if sys.argv and "evaluate" in sys.argv \
        else "drake-us evaluate " + " ".join(f"{k}={v}" for k, v in vars(args).items()
                                             if k != "func")
    models_dir = args.models if args.models is not None else default_models_dir(args.out)
    try:
        results = run_evaluation(data, tasks, args.out, train, measure, models_dir=models_dir,
                                 retrain=args.retrain, progress=progress, command=command)
    except (EvaluationError, DatasetError, TrainingError) as e:
        raise CliError(str(e)) from None
    print((args.out / "summary.md").read_text())
    print(f"drake-us evaluate: {len(results)} task(s) -> {args.out}", file=sys.stderr)
    return 0
