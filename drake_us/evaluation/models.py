"""Per-task models for the evaluation, trained on the task's training frames only, and cached.

A task's cache directory ``<models>/<task>/`` holds

- ``skill/``: the :class:`~drake_us.skills.SkillModel` (MAE encoder + image-only GMM policy +
  MC baseline) written by ``SkillModel.save`` and read by its validated ``load``;
- ``state_policy/``: the state-conditioned GMM policy ``(v_t, w_t) -> w_{t+1}`` on the same
  encoder (``settings.json`` + pickle-free ``params.npz``);
- ``nodes.npz``: every training node ``(v, w)`` (t-SNE picture, k-NN on the features, the
  m-sigma regions' coverage of the training nodes);
- ``key.json``: the cache key and what went into it, written last (a crash leaves no key).

The key hashes the data set's identity (its stored generator configuration, which includes the
simulator code fingerprint, or else the file's SHA-256), the task and its training keys, the
training settings and a fingerprint of the skill-learning source. A matching key is reused;
anything else retrains.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

import drake_us
from drake_us.demos.dataset import DemoDataset, file_sha256
from drake_us.demos.splits import task_split
from drake_us.evaluation.settings import TrainSettings
from drake_us.skills.model import ModelLoadError, SkillModel
from drake_us.skills.pipeline import evenly_spaced, fit_skill_model, load_split_arrays
from drake_us.skills.policy import GmmSkillPolicy, canonical_w, make_transitions

CACHE_VERSION = 2


class EvaluationError(ValueError):
    """The evaluation cannot run (missing data, a task without test or training frames, ...)."""


@dataclass
class TaskModels:
    """What the evaluation of one task uses."""

    skill: SkillModel
    state_policy: GmmSkillPolicy | None
    nodes_v: NDArray[np.float64]
    nodes_w: NDArray[np.float64]
    key: str
    reused: bool
    train_seconds: float
    train_frames: int
    # Wall seconds of each training stage (``load``, ``mae``, ``features``, ``gmm``, ``mc``,
    # ``state_gmm``; an older cache also has ``nodes``, a second encoding of the training frames);
    # empty for an older cache.
    train_stage_seconds: dict[str, float] = field(default_factory=dict)


def skills_fingerprint() -> str:
    """SHA-256 (16 hex) of the skill-learning source: a changed learner invalidates the cache."""

    root = Path(drake_us.__file__).parent
    h = hashlib.sha256()
    for f in sorted((root / "skills").glob("*.py")):
        h.update(f.name.encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:16]


def dataset_identity(path: str | Path) -> str:
    """The stored generator configuration of a synthetic set, else the file's SHA-256."""

    with DemoDataset(path) as ds:
        cfg = ds.attrs.get("generator_config")
    if isinstance(cfg, bytes):
        cfg = cfg.decode()
    if isinstance(cfg, str) and cfg:
        return "generator_config:" + hashlib.sha256(cfg.encode()).hexdigest()
    return "sha256:" + file_sha256(path)


def cache_key(data_identity: str, task: str, train_keys: list[tuple[int, int]],
              train: TrainSettings, state_variant: bool) -> tuple[str, dict[str, Any]]:
    """``(hex key, the JSON-able description it hashes)``."""
    desc = {"cache_version": CACHE_VERSION, "data": data_identity, "task": task,
            "train_keys": [list(k) for k in train_keys], "train": train.to_dict(),
            "state_variant": bool(state_variant), "skills_code": skills_fingerprint()}
    blob = json.dumps(desc, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest(), desc


def _save_state_policy(policy: GmmSkillPolicy, d: Path) -> None:
    d.mkdir(parents=True, exist_ok=True)
    (d / "settings.json").write_text(json.dumps(policy.settings(), sort_keys=True) + "\n")
    np.savez(d / "params.npz", **policy.get_params_arrays())


def _load_state_policy(d: Path) -> GmmSkillPolicy:
    try:
        settings = json.loads((d / "settings.json").read_text())
        with np.load(d / "params.npz", allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        return GmmSkillPolicy.from_arrays(settings, arrays)
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise ModelLoadError(f"{d}: cannot load the state-conditioned policy ({e})") from e


def _read_key(d: Path) -> str | None:
    try:
        return json.loads((d / "key.json").read_text()).get("key")
    except (OSError, ValueError, AttributeError):
        return None


def get_task_models(data: str | Path, task: str, models_dir: str | Path, train: TrainSettings,
                    state_variant: bool = True, data_identity: str | None = None,
                    retrain: bool = False, progress: bool = True,
                    log: Any = None) -> TaskModels:
    """Load the cached models of ``task`` if their key matches, else train and cache them.

    Training reads only the task's training demonstrations (``load_split_arrays(..., "train")``):
    the MAE, its fixed patch set, the feature standardisation, both GMMs and the MC scorer never
    see a test frame.
    """

    with DemoDataset(data) as ds:
        sp = task_split(task).restrict(ds.keys())
    if not sp.train:
        raise EvaluationError(f"{data}: holds none of the training demonstrations of task {task}")
    ident = data_identity or dataset_identity(data)
    key, desc = cache_key(ident, task, list(sp.train), train, state_variant)
    d = Path(models_dir) / task
    if not retrain and _read_key(d) == key:
        try:
            skill = SkillModel.load(d / "skill")
            state = _load_state_policy(d / "state_policy") if state_variant else None
            with np.load(d / "nodes.npz", allow_pickle=False) as z:
                nv, nw = z["v"], z["w"]
            meta = json.loads((d / "key.json").read_text())
            return TaskModels(skill, state, nv, nw, key, True,
                              float(meta.get("train_seconds", 0.0)),
                              int(meta.get("train_frames", 0)),
                              dict(meta.get("train_stage_seconds", {})))
        except (ModelLoadError, OSError, ValueError, KeyError) as e:
            if log:
                log(f"cached models of {task} unusable ({e}); retraining")
    if d.exists():
        shutil.rmtree(d)
    d.mkdir(parents=True)
    t0 = time.perf_counter()
    arr = load_split_arrays(data, task, "train")
    stages = {"load": time.perf_counter() - t0}
    mc_kw = {"epochs": train.mc_epochs, "hidden": train.mc_hidden,
             "objective": train.mc_objective}
    feats: dict[str, Any] = {}
    skill = fit_skill_model(
        arr.images, arr.w, arr.episode, mae_config=train.mae, mae_train=train.mae_train,
        features_out=feats,
        policy_kwargs={"n_components": train.components, "n_init": train.n_init,
                       "reg_covar": train.reg_covar},
        mc_kwargs=mc_kw, train_mc=True, mae_max_images=train.mae_max_images, bic_ks=(),
        fixed_patches=train.fixed_patches,
        gmm_max_nodes=train.gmm_max_nodes,
        checkpoint_dir=None, progress=progress,
        metadata={"split": task, "evaluation_cache_key": key,
                  "train_demos": [list(k) for k in sp.train]})
    assert skill is not None  # single process: rank 0
    rep = skill.metadata.get("training", {})
    for name, part in (("mae", "mae"), ("features", "features"), ("gmm", "policy"),
                       ("mc", "mc")):
        if isinstance(rep.get(part), dict) and "seconds" in rep[part]:
            stages[name] = float(rep[part]["seconds"])
    V = feats["v"]  # the features the GMM was fitted on: every training frame's, once
    state = None
    if state_variant:
        t = time.perf_counter()
        Vt, Wt, Wn = make_transitions(V, arr.w, arr.episode)
        g = evenly_spaced(Vt.shape[0], train.gmm_max_nodes)
        Vt, Wt, Wn = Vt[g], Wt[g], Wn[g]
        state = GmmSkillPolicy(n_components=train.state_components, n_init=train.n_init,
                               reg_covar=train.reg_covar, condition_on_state=True,
                               seed=train.mae_train.seed).fit(Vt, Wt, Wn)
        stages["state_gmm"] = time.perf_counter() - t
    nv, nw = V, canonical_w(arr.w)
    seconds = time.perf_counter() - t0
    if log:
        log(f"{task}: trained in {seconds:.0f} s ("
            + ", ".join(f"{k} {v:.0f} s" for k, v in stages.items()) + ")")
    skill.save(d / "skill")
    if state is not None:
        _save_state_policy(state, d / "state_policy")
    np.savez(d / "nodes.npz", v=nv, w=nw)
    (d / "key.json").write_text(json.dumps(
        {"key": key, "train_seconds": seconds, "train_frames": int(arr.w.shape[0]),
         "train_stage_seconds": stages,
         "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "desc": desc},
        indent=2, sort_keys=True, default=str) + "\n")
    return TaskModels(skill, state, nv, nw, key, False, seconds, int(arr.w.shape[0]), stages)
