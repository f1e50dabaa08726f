"""``drake-us train``: MAE encoder + GMM skill policy + MC baseline -> one model directory.

    drake-us train --data data/benchmark.h5 --split intra-patient --out models/skills/default

Scale-out: the same command under ``torchrun --nproc-per-node N --no-python drake-us train ...``
trains the MAE with DistributedDataParallel; rank 0 fits the GMM and MC and writes the model.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from dataclasses import replace
from pathlib import Path

from drake_us.checks import check_range
from drake_us.cli import CliError
from drake_us.demos.dataset import DatasetError, file_sha256
from drake_us.skills import recipe
from drake_us.skills.mae import MaeConfigError
from drake_us.skills.mc import OBJECTIVES
from drake_us.skills.model import MANIFEST, ModelLoadError, SkillModel
from drake_us.skills.patches import FIXED_METHODS
from drake_us.skills.pipeline import fit_skill_model, load_split_arrays
from drake_us.skills.policy import PolicyError
from drake_us.skills.targets import TARGETS, TargetError, check_target
from drake_us.skills.training import TrainingError, distributed_context


def _int_list(s: str) -> tuple[int, ...]:
    try:
        vals = tuple(int(x) for x in s.split(",") if x.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {s!r}") from None
    if any(v < 1 for v in vals):
        raise argparse.ArgumentTypeError(f"values must be >= 1, got {s!r}")
    return vals


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="train MAE + GMM skill policy + MC baseline into a model dir",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", required=True, type=Path, help="demonstration data set (HDF5)")
    p.add_argument("--split", default="intra-patient",
                   help="task whose training demos are used (default intra-patient)")
    p.add_argument("--out", required=True, type=Path, help="model directory to write")
    p.add_argument("--overwrite", action="store_true", help="replace an existing model in --out")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default="cpu", help="torch device for MAE training (default cpu)")
    p.add_argument("--threads", type=int, default=None, help="torch intra-op threads")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    g = p.add_argument_group("MAE")
    g.add_argument("--epochs", type=int, default=None, help="default: the recipe")
    g.add_argument("--batch-size", type=int, default=None, help="default: the recipe")
    g.add_argument("--lr", type=float, default=None, help="default: the recipe")
    g.add_argument("--width", type=int, default=None,
                   help="encoder width (default: the recipe; the paper's tokens: 784)")
    g.add_argument("--depth", type=int, default=None, help="encoder blocks")
    g.add_argument("--heads", type=int, default=None, help="attention heads (encoder, decoder)")
    g.add_argument("--decoder-width", type=int, default=None)
    g.add_argument("--decoder-depth", type=int, default=None)
    g.add_argument("--feature", default=None,
                   help="how the 40-D feature is read from the tokens: readout, prenorm, "
                        "postnorm, decoder_embed (channel sums), linear (one learned linear "
                        "map of all 40 normed tokens)")
    g.add_argument("--aux-weight", type=float, default=None,
                   help="weight of the auxiliary w head (0: pure MAE)")
    g.add_argument("--train-mask", default=None,
                   help="visible patches while training: random (the paper) or fixed")
    g.add_argument("--augment", type=float, default=None,
                   help="gain jitter amplitude while training (0: none)")
    g.add_argument("--aux-pose-weight", type=float, default=None,
                   help="weight of the quaternion against the wrench in the auxiliary loss")
    g.add_argument("--fixed-patches", choices=FIXED_METHODS, default=recipe.FIXED_PATCHES,
                   help="how the 40 inference patches are chosen (default: the recipe's "
                        f"{recipe.FIXED_PATCHES})")
    g.add_argument("--mae-max-images", type=int, default=None,
                   help="train the MAE on at most this many evenly spaced frames (0 = all)")
    g.add_argument("--encoder-from", type=Path, default=None, metavar="MODEL_DIR",
                   help="reuse the encoder of this model directory (e.g. the shipped "
                        "models/skills/default): no MAE training, the MAE options do not apply")
    g.add_argument("--checkpoint-dir", type=Path, default=None,
                   help="resumable checkpoints (default OUT/checkpoints, removed on success)")
    g.add_argument("--keep-checkpoints", action="store_true")
    g.add_argument("--no-resume", action="store_true", help="ignore an existing checkpoint")
    g = p.add_argument_group("GMM skill policy")
    g.add_argument("--components", type=int, default=16, help="K (default 16)")
    g.add_argument("--n-init", type=int, default=None, help="EM starts (default: the recipe)")
    g.add_argument("--gmm-max-nodes", type=int, default=None,
                   help="fit the GMM on at most this many evenly spaced frames (default: the "
                        "recipe; 0 = all)")
    g.add_argument("--reg-covar", type=float, default=recipe.GMM_REG_COVAR)
    g.add_argument("--m-sigma", type=float, default=3.0)
    g.add_argument("--reading", choices=("mass", "literal"), default="mass")
    g.add_argument("--condition-on-state", action="store_true",
                   help="the paper's (v_t, w_t) -> w_{t+1} variant")
    g.add_argument("--state-part", choices=("w", "orientation"), default="w",
                   help="what of w_t a state-conditioned policy reads: w (orientation and "
                        "wrench; default) or orientation (so its force does not follow the "
                        "measured one)")
    g.add_argument("--target", choices=TARGETS, default="absolute",
                   help="what the policy predicts: absolute (the paper's w: orientation and "
                        "wrench now; default) or relative (the rotation over --horizon s in "
                        "the probe frame and the wrench then; composed with the measured pose "
                        "in the loop) or goal (the rotation to the demonstration's longest "
                        "still hold and the wrench there; composed likewise)")
    g.add_argument("--horizon", type=float, default=None,
                   help="look-ahead of a relative target (s; default 1.0)")
    g.add_argument("--bic-ks", type=_int_list, default=(4, 8, 12, 16, 20, 24),
                   help="K values for the BIC report, comma-separated ('' to skip)")
    g = p.add_argument_group("MC baseline")
    g.add_argument("--no-mc", action="store_true", help="do not train the MC baseline")
    g.add_argument("--mc-epochs", type=int, default=None, help="default: the recipe")
    g.add_argument("--mc-hidden", type=_int_list, default=None,
                   help="scorer hidden widths, comma-separated (default: the recipe)")
    g.add_argument("--mc-objective", choices=OBJECTIVES, default=recipe.MC_OBJECTIVE,
                   help=f"scorer training (default {recipe.MC_OBJECTIVE}; kernel: regressed "
                        "bounded similarity with near misses; similarity: regressed negative "
                        "squared distance; infonce: contrastive, in-batch negatives)")
    g.add_argument("--mc-candidates", type=int, default=50, help="default N (50..10000)")
    p.set_defaults(func=run)


def check_device(name: str) -> None:
    """``--device`` names a torch device that exists on this machine; ``CliError`` otherwise."""
    import torch


    try:
        dev = torch.device(name)
    except (RuntimeError, TypeError, ValueError):
        raise CliError(f"--device {name!r}: not a torch device (cpu, cuda, cuda:N, mps)") from None
    if dev.type == "cpu":
        return
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            built = "with" if torch.backends.cuda.is_built() else "without"
            raise CliError(f"--device {name}: no CUDA device is available (torch "
                           f"{torch.__version__}, built {built} CUDA); use --device cpu")
        n = torch.cuda.device_count()
        if (dev.index or 0) >= n:
            raise CliError(f"--device {name}: this machine has {n} CUDA device(s): "
                           f"cuda:0..cuda:{n - 1}")
        return
    if dev.type == "mps" and torch.backends.mps.is_available():
        return
    raise CliError(f"--device {name}: not available on this machine; use cpu or cuda[:N]")


def run(args: argparse.Namespace) -> int:
    import torch

    if args.threads is not None:
        if args.threads < 1:
            raise CliError(f"--threads must be >= 1, got {args.threads}")
        torch.set_num_threads(args.threads)
    check_device(args.device)
    for value, flag, hi in ((args.lr, "--lr", 1.0), (args.reg_covar, "--reg-covar", 1.0),
                            (args.m_sigma, "--m-sigma", 10.0)):
        if value is not None:  # None: the recipe's value
            check_range(value, flag, 0.0, hi, lo_open=True, error=CliError)
    if args.state_part != "w" and not args.condition_on_state:
        raise CliError("--state-part applies with --condition-on-state only")
    if args.target != "relative" and args.horizon is not None:
        raise CliError("--horizon applies to --target relative only")
    horizon = (1.0 if args.horizon is None else args.horizon) \
        if args.target == "relative" else None
    try:
        check_target(args.target, horizon)
    except TargetError as e:
        raise CliError(f"--horizon: {e}") from None
    encoder = None
    if args.encoder_from is not None:
        mae_flags = [f for f, v in (("--epochs", args.epochs), ("--batch-size", args.batch_size),
                                    ("--lr", args.lr), ("--width", args.width),
                                    ("--depth", args.depth), ("--heads", args.heads),
                                    ("--decoder-width", args.decoder_width),
                                    ("--decoder-depth", args.decoder_depth),
                                    ("--feature", args.feature),
                                    ("--aux-weight", args.aux_weight),
                                    ("--train-mask", args.train_mask),
                                    ("--augment", args.augment),
                                    ("--aux-pose-weight", args.aux_pose_weight),
                                    ("--mae-max-images", args.mae_max_images))
                     if v is not None]
        if mae_flags:
            raise CliError(f"--encoder-from reuses a trained encoder; {', '.join(mae_flags)} "
                           "do not apply")
        try:
            encoder = SkillModel.load(args.encoder_from).encoder
        except ModelLoadError as e:
            raise CliError(f"--encoder-from: {e}") from None
    if not args.data.is_file():
        raise CliError(f"--data {args.data}: no such file")
    if args.out.exists() and not args.out.is_dir():
        raise CliError(f"--out {args.out}: exists and is not a directory")
    if (args.out / MANIFEST).exists() and not args.overwrite:
        raise CliError(f"--out {args.out}: already holds a model (use --overwrite)")
    if args.mae_max_images is None:
        args.mae_max_images = recipe.MAE_MAX_IMAGES or 0
    if args.mc_epochs is None:
        args.mc_epochs = recipe.MC_EPOCHS
    if args.n_init is None:
        args.n_init = recipe.GMM_N_INIT
    if args.gmm_max_nodes is None:
        args.gmm_max_nodes = recipe.GMM_MAX_NODES or 0
    if args.mae_max_images < 0:
        raise CliError(f"--mae-max-images must be >= 0, got {args.mae_max_images}")
    if not 1 <= args.mc_candidates <= 10_000:
        raise CliError(f"--mc-candidates must be in 1..10000, got {args.mc_candidates}")
    try:
        over = {k: v for k, v in (
            ("embed_dim", args.width), ("depth", args.depth), ("num_heads", args.heads),
            ("decoder_heads", args.heads), ("decoder_dim", args.decoder_width),
            ("decoder_depth", args.decoder_depth), ("feature", args.feature),
            ("aux_weight", args.aux_weight), ("train_mask", args.train_mask),
            ("augment", args.augment), ("aux_pose_weight", args.aux_pose_weight))
            if v is not None}
        mae_cfg = replace(recipe.MAE_RECIPE, **over)
        tover = {k: v for k, v in (("epochs", args.epochs), ("batch_size", args.batch_size),
                                   ("lr", args.lr)) if v is not None}
        mae_train = replace(recipe.MAE_TRAIN_RECIPE, seed=args.seed, **tover)
    except (MaeConfigError, TrainingError) as e:
        raise CliError(str(e)) from None
    try:
        data = load_split_arrays(args.data, args.split, "train")
    except (DatasetError, TrainingError, ValueError) as e:
        raise CliError(str(e)) from None
    rank, _ = distributed_context(args.device)
    progress = not args.no_progress
    if rank == 0:
        print(f"drake-us train: {len(data.keys)} demonstrations, {data.images.shape[0]} frames "
              f"of task {args.split} from {args.data}", file=sys.stderr)
    ck = args.checkpoint_dir if args.checkpoint_dir is not None else args.out / "checkpoints"
    meta = {"split": args.split, "dataset_file": args.data.name,
            "dataset_sha256": file_sha256(args.data) if rank == 0 else None,
            "train_demos": [list(k) for k in data.keys], "torch_version": torch.__version__,
            "encoder_from": None if args.encoder_from is None else str(args.encoder_from),
            "command": " ".join(["drake-us", *sys.argv[1:]]) if sys.argv else "drake-us train"}
    try:
        model = fit_skill_model(
            data.images, data.w, data.episode, mae_config=mae_cfg, mae_train=mae_train,
            policy_kwargs={"n_components": args.components, "n_init": args.n_init,
                           "reg_covar": args.reg_covar, "m_sigma": args.m_sigma,
                           "reading": args.reading,
                           "condition_on_state": args.condition_on_state,
                           "state_part": args.state_part},
            mc_kwargs={"epochs": args.mc_epochs, "n_candidates": args.mc_candidates,
                       "objective": args.mc_objective,
                       "hidden": args.mc_hidden or recipe.MC_HIDDEN},
            train_mc=not args.no_mc, mae_max_images=args.mae_max_images or None,
            fixed_patches=args.fixed_patches,
            bic_ks=args.bic_ks, gmm_max_nodes=args.gmm_max_nodes or None,
            checkpoint_dir=ck, resume=not args.no_resume, progress=progress,
            device=args.device, metadata=meta, encoder=encoder, target=args.target,
            horizon_s=horizon, rate_hz=data.rate_hz)
    except (TrainingError, PolicyError, ValueError) as e:
        raise CliError(str(e)) from None
    if model is None:  # a non-zero torchrun rank
        return 0
    model.save(args.out)
    if args.checkpoint_dir is None and not args.keep_checkpoints:
        shutil.rmtree(ck, ignore_errors=True)
    rep = model.metadata["training"]
    summary = {"out": str(args.out), "frames": rep["n_frames"], "target": model.target,
               "horizon_s": model.horizon_s,
               "mae_final_loss": (rep["mae"]["loss_per_epoch"][-1]
                                  if "loss_per_epoch" in rep["mae"] else None),
               "bic": rep["policy"]["bic"], "seconds_total": round(rep["seconds_total"], 1),
               "unstable_fraction_train": rep["policy"]["unstable_fraction_train"]}
    print(json.dumps(summary, indent=2))
    return 0
