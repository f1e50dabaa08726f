"""Training all three parts (MAE, GMM skill policy, MC baseline) into one :class:`SkillModel`.

``fit_skill_model`` works on arrays; ``load_split_arrays`` reads a task split's training frames
from a demonstration HDF5 file (:mod:`drake_us.demos.dataset`). ``drake-us train`` is these two
calls plus ``SkillModel.save``.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from drake_us.demos.dataset import DemoDataset
from drake_us.demos.splits import task_split
from drake_us.skills.inference import NumpyMaeEncoder
from drake_us.skills.mae import MaeConfig, MaeEncoder
from drake_us.skills.mc import McBaseline
from drake_us.skills.model import SkillModel
from drake_us.skills.patches import select_fixed_indices
from drake_us.skills.policy import GmmSkillPolicy, bic_scan, canonical_w, make_transitions
from drake_us.skills.targets import (
    COMPOSED,
    MIN_HOLD_S,
    TargetError,
    check_target,
    goal_targets,
    horizon_frames,
    relative_targets,
)
from drake_us.skills.training import MaeTrainConfig, TrainingError, distributed_context, train_mae


@dataclass
class TrainingData:
    """Frames of one split: images uint8 [N,224,224], w [N,10] (quat wxyz + wrench, SI),
    episode [N] (one id per demonstration, frames in time order), keys (volunteer, demo)."""

    images: NDArray[np.uint8]
    w: NDArray[np.float64]
    episode: NDArray[np.int64]
    keys: list[tuple[int, int]]
    #: frame rate (Hz): the median frame spacing within the demonstrations (10 Hz if unknown)
    rate_hz: float = 10.0


def load_split_arrays(path: str | Path, split: str, part: str = "train") -> TrainingData:
    """Read the ``part`` ('train' or 'test') frames of task ``split`` from a data-set file.

    Demonstrations of the split that the file lacks are skipped; none present is an error.
    """

    if part not in ("train", "test"):
        raise TrainingError(f"part must be 'train' or 'test', got {part!r}")
    sp = task_split(split)
    with DemoDataset(path) as ds:
        sp = sp.restrict(ds.keys())
        keys = list(sp.train if part == "train" else sp.test)
        if not keys:
            raise TrainingError(f"{path}: holds none of the {part} demonstrations of task "
                                f"{sp.name}")
        arr = ds.load_arrays(keys, images=True)
    w = np.concatenate([arr["quat"], arr["wrench"]], axis=1)
    episode = arr["volunteer"] * 1000 + arr["demo"]
    same = episode[1:] == episode[:-1]
    dt = np.diff(arr["time"])[same]
    rate = float(1.0 / np.median(dt)) if dt.size and np.median(dt) > 0 else 10.0
    return TrainingData(images=arr["images"], w=w, episode=episode.astype(np.int64),
                        keys=[tuple(k) for k in keys], rate_hz=rate)


def evenly_spaced(n: int, at_most: int | None) -> NDArray[np.int64]:
    """Indices of at most ``at_most`` evenly spaced rows of ``n`` (all if None or n fewer)."""
    if at_most is None or n <= at_most:
        return np.arange(n, dtype=np.int64)
    return np.linspace(0, n - 1, at_most).astype(np.int64)


def fit_skill_model(images: NDArray[np.uint8], w: NDArray, episode: NDArray | None = None, *,
                    mae_config: MaeConfig | None = None, mae_train: MaeTrainConfig | None = None,
                    policy_kwargs: dict[str, Any] | None = None,
                    mc_kwargs: dict[str, Any] | None = None, train_mc: bool = True,
                    mae_max_images: int | None = None, fixed_patches: str = "variance",
                    bic_ks: tuple[int, ...] = (4, 8, 12, 16, 20, 24), bic_max_nodes: int = 5000,
                    gmm_max_nodes: int | None = None,
                    checkpoint_dir: str | Path | None = None, resume: bool = True,
                    progress: bool = True, device: str = "cpu",
                    metadata: dict[str, Any] | None = None, encoder: MaeEncoder | None = None,
                    target: str = "absolute", horizon_s: float | None = None,
                    rate_hz: float = 10.0, features_out: dict[str, Any] | None = None
                    ) -> SkillModel | None:
    """Train MAE, then the GMM policy and the MC baseline on the MAE's features.

    ``encoder``: a trained ``MaeEncoder`` (or a loaded model's ``NumpyMaeEncoder``) to reuse
    (e.g. a shipped model's): the MAE is not trained, only the GMM and MC are fitted on its
    features; the returned model's encoder is a ``NumpyMaeEncoder`` (with the torch module).
    ``target``/``horizon_s``: what the
    policy predicts (``drake_us.skills.targets``): ``absolute`` (the paper's w) or ``relative``
    (rotation over ``horizon_s`` s in the probe frame + the wrench then; nodes are the frames
    whose ``t + H`` lies in the same demonstration, ``H`` in frames at ``rate_hz``).

    ``mae_max_images`` trains the MAE on at most that many evenly spaced frames (neighbouring
    10 Hz frames are nearly identical); ``gmm_max_nodes`` likewise bounds the nodes the GMM and
    the MC scorer are fitted on (None: every frame). Under ``torchrun`` the MAE
    trains on all ranks; only rank 0 continues and returns the model (others return ``None``).
    ``metadata`` is merged into the model's metadata next to a training report.
    ``features_out``: a dict that receives ``"v"``, the 40-D features of every given frame (in
    order), so a caller that needs them (the evaluation's node cache) does not encode twice.
    """

    mae_config = mae_config or MaeConfig()
    mae_train = mae_train or MaeTrainConfig()
    policy_kwargs = dict(policy_kwargs or {})
    policy_kwargs.setdefault("seed", mae_train.seed)
    mc_kwargs = dict(mc_kwargs or {})
    mc_kwargs.setdefault("seed", mae_train.seed)
    w = np.asarray(w, dtype=np.float64)
    n = images.shape[0]
    if w.shape != (n, 10):
        raise TrainingError(f"w must be [{n}, 10] to match the images, got {w.shape}")
    episode = np.zeros(n, np.int64) if episode is None else np.asarray(episode)
    try:
        target, horizon_s = check_target(target, horizon_s)
    except TargetError as e:
        raise TrainingError(str(e)) from None
    report: dict[str, Any] = {"n_frames": int(n), "target": target, "horizon_s": horizon_s}

    t0 = time.perf_counter()

    def say(msg: str) -> None:
        if progress:
            print(f"[{time.perf_counter() - t0:7.1f} s] {msg}", file=sys.stderr, flush=True)

    if encoder is None:
        encoder = _train_encoder(images, w, episode, mae_config, mae_train, mae_max_images,
                                 fixed_patches, checkpoint_dir, resume, progress, device, report)
        if encoder is None:  # a non-zero torchrun rank
            return None
        say(f"MAE done ({report['mae']['n_images']} images, final loss "
            f"{report['mae']['loss_per_epoch'][-1]:.4f}); features of {n} frames")
    else:
        report["mae"] = {"reused": True, "config": encoder.model.config.to_dict()}
        say(f"reusing the given encoder; features of {n} frames")

    # Features here and at inference come from the numpy encoder (the torch module stays inside
    # it for saving): the GMM is fitted on the very arithmetic the control loop runs.
    if not isinstance(encoder, NumpyMaeEncoder):
        encoder = NumpyMaeEncoder.from_encoder(encoder)
    t1 = time.perf_counter()
    V = encoder.features(images)
    report["features"] = {"seconds": time.perf_counter() - t1, "fixed_patches": fixed_patches,
                          "std_min": float(V.std(0).min()), "std_max": float(V.std(0).max())}
    if features_out is not None:
        features_out["v"] = V
    w_now = w  # the frames' own w: the state of a state-conditioned composed target
    if target in COMPOSED:
        if target == "goal":
            rows, w = goal_targets(w, episode, rate_hz)
            if rows.size == 0:
                raise TrainingError("target 'goal': no demonstration holds still for "
                                    f"{MIN_HOLD_S} s (still_hold)")
            what = "goal targets (to each demonstration's longest still hold)"
        else:
            h = horizon_frames(horizon_s, rate_hz)
            rows, w = relative_targets(w, episode, h)
            if rows.size == 0:
                raise TrainingError(f"target 'relative': no frame has t + {h} frames in its "
                                    "demonstration (demonstrations too short for the horizon)")
            report["horizon_frames"] = h
            what = f"relative targets over {h} frames ({horizon_s} s)"
        V, episode, n, w_now = V[rows], episode[rows], int(rows.size), w_now[rows]
        report[f"n_nodes_{target}"] = n
        say(f"{what}: {n} nodes")
    t2 = time.perf_counter()
    policy = GmmSkillPolicy(**policy_kwargs)
    say(f"GMM: K={policy.n_components}, n_init={policy.n_init}, {n} nodes")
    if policy.condition_on_state:
        if target in COMPOSED:  # (v_t, w_t) -> (rotation over H / to the goal, wrench then)
            Vt, Wt, Wn = V, w_now, w
        else:
            Vt, Wt, Wn = make_transitions(V, w, episode)
        g = evenly_spaced(Vt.shape[0], gmm_max_nodes)
        policy.fit(Vt[g], Wt[g], Wn[g])
        frac = policy.unstable_fractions(Vt, Wt)
    else:
        Vt = V
        g = evenly_spaced(n, gmm_max_nodes)
        policy.fit(V[g], w[g])
        frac = policy.unstable_fractions(V)
    report["policy_nodes"] = int(g.size)
    report["policy"] = {"seconds": time.perf_counter() - t2, "converged": policy.converged_,
                        "n_iter": policy.n_iter_, "bic": policy.bic_,
                        "mean_log_likelihood": policy.train_log_likelihood_,
                        "unstable_fraction_train": frac}
    if bic_ks:
        say(f"BIC scan over K={list(bic_ks)} on <= {bic_max_nodes} nodes")
        t3 = time.perf_counter()
        kw = {k: v for k, v in policy_kwargs.items()
              if k in ("reg_covar", "n_init", "max_iter", "tol", "init_params")}
        if policy.condition_on_state:
            bic = bic_scan(Vt, Wt, bic_ks, W_next=Wn, max_nodes=bic_max_nodes,
                           seed=policy.seed, **kw)
        else:
            bic = bic_scan(V, w, bic_ks, max_nodes=bic_max_nodes, seed=policy.seed, **kw)
        report["bic_scan"] = {"max_nodes": bic_max_nodes, "bic": {str(k): v for k, v in
                                                                   bic.items()},
                              "seconds": time.perf_counter() - t3}

    mc = None
    if train_mc:
        say("MC baseline scorer")
        t4 = time.perf_counter()
        gm = evenly_spaced(n, gmm_max_nodes)
        mc = McBaseline(**mc_kwargs).fit(V[gm], w[gm], progress=progress)
        report["mc"] = {"seconds": time.perf_counter() - t4, "loss_per_epoch": mc.loss_history_}
    report["seconds_total"] = time.perf_counter() - t0
    say("done")
    meta = {"seed": mae_train.seed, "training": report}
    meta.update(metadata or {})
    return SkillModel(encoder=encoder, policy=policy, mc=mc, metadata=meta, target=target,
                      horizon_s=horizon_s)


def _train_encoder(images, w, episode, mae_config, mae_train, mae_max_images, fixed_patches,
                   checkpoint_dir, resume, progress, device, report) -> MaeEncoder | None:
    """Train the MAE (the first stage of ``fit_skill_model``); None on a non-zero rank."""
    t0 = time.perf_counter()
    n = images.shape[0]
    sel = np.arange(n)
    if mae_max_images is not None and n > mae_max_images:
        sel = np.linspace(0, n - 1, mae_max_images).astype(np.int64)
    # The inference patch set is chosen first: the auxiliary head trains on its feature.
    wc = canonical_w(w)
    fixed = select_fixed_indices(images, mae_config.num_kept, method=fixed_patches,
                                 seed=mae_train.seed, w=wc, groups=episode)
    targets = None
    if mae_config.aux_weight > 0:
        sd = wc.std(0)
        targets = ((wc - wc.mean(0)) / np.where(sd > 1e-9, sd, 1.0))[sel]
    model, history = train_mae(images[sel], mae_config, mae_train, checkpoint_dir=checkpoint_dir,
                               resume=resume, progress=progress, device=device,
                               targets=targets, fixed_indices=fixed)
    rank, _ = distributed_context(device)
    if rank != 0:
        return None
    model = model.cpu()
    report["mae"] = {"n_images": int(sel.size), "loss_per_epoch": history,
                     "seconds": time.perf_counter() - t0, **mae_train.to_dict(),
                     "config": mae_config.to_dict()}
    return MaeEncoder(model, fixed)
