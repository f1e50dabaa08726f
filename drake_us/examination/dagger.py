"""DAgger with the synthetic sonographer in the Drake loop (``drake-us dagger``).

Round ``r`` (1, 2, ...) runs the round-``r-1`` skill (round 0: the given relative-target model,
fitted on the demonstrations) in closed loop from varied placements of training volunteers, with
the expert as a shadow beside it (``drake_us.systems.dagger.AddShadowExpert``): per policy tick
the recorder keeps the skill's image feature, the measured pose and the expert's command. The
ticks become relative nodes (``drake_us.skills.dagger.expert_relative_targets``), are added to
those of the earlier rounds, and the GMM is refitted on the demonstrations' nodes plus all DAgger
nodes (``aggregate_nodes``, ``refit_policy``); the encoder is the base model's, unchanged. The
refitted model of round ``r`` is ``OUT/round{r}`` (a model directory ``drake-us examine --model``
reads); the nodes are ``OUT/nodes.npz``, the log ``OUT/dagger.json``.

Episodes: round ``r``'s episode ``j`` is a volunteer of the split's training set (drawn from
``SeedSequence([seed, r])``) at placement case 1 of ``Reachability(v).placements(2,
placement_seed)`` with ``placement_seed = DAGGER_PLACEMENT_SEED + 100000 seed + 1000 r + j``
(never the examination benchmark's placements of its small seeds), run like a benchmark episode
(``drake_us.examination.benchmark.run_episode``) with the ``skill`` policy.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from functools import partial
from pathlib import Path

import numpy as np

from drake_us.cohort import volunteer as cohort_volunteer
from drake_us.control import Phase as ControllerPhase
from drake_us.demos.splits import task_split
from drake_us.demos.strategy import Habits
from drake_us.demos.strategy import Phase as ExpertPhase
from drake_us.engine import map_tasks
from drake_us.examination.benchmark import Episode, episode_seed, run_episode
from drake_us.examination.placements import Reachability
from drake_us.skills import SkillModel
from drake_us.skills.dagger import (
    DaggerError,
    DaggerNodes,
    aggregate_nodes,
    expert_relative_targets,
    refit_policy,
)
from drake_us.skills.pipeline import evenly_spaced, load_split_arrays
from drake_us.skills.recipe import GMM_MAX_NODES
from drake_us.skills.targets import horizon_frames, relative_targets
from drake_us.systems.dagger import AddShadowExpert
from drake_us.systems.expert import expert_habits

#: Placement seeds of DAgger episodes start here (the benchmark's default seed is 0).
DAGGER_PLACEMENT_SEED = 1_000_000
SCAN = int(ControllerPhase.SCAN)


@dataclass(frozen=True)
class DaggerConfig:
    """How ``run_dagger`` collects and refits (SI units; see the module docstring).

    ``dagger_fraction``: the least share of DAgger nodes in each refit (demonstration nodes are
    thinned, evenly spaced, to make it); ``max_angle_deg``: DAgger nodes rotating more are
    dropped; ``max_nodes``: nodes of each fit (the recipe's ``GMM_MAX_NODES``).
    """

    rounds: int = 1
    episodes_per_round: int = 8
    seed: int = 0
    scan_s: float = 20.0
    align_s: float = 2.0
    scenario: str = "ci"
    dagger_fraction: float = 0.25
    max_angle_deg: float | None = 90.0
    max_nodes: int = GMM_MAX_NODES or 20000

    def __post_init__(self) -> None:
        for name, v, lo in (("rounds", self.rounds, 1),
                            ("episodes_per_round", self.episodes_per_round, 1)):
            if isinstance(v, bool) or int(v) != v or v < lo:
                raise DaggerError(f"DAgger {name} must be an integer >= {lo}, got {v!r}")
        if not (0 < self.scan_s <= 600 and 0 < self.align_s <= 60):
            raise DaggerError(f"DAgger scan_s {self.scan_s} must be in (0, 600] s and align_s "
                              f"{self.align_s} in (0, 60] s")
        if not 0 <= self.dagger_fraction < 1:
            raise DaggerError(f"DAgger dagger_fraction must be in [0, 1), got "
                              f"{self.dagger_fraction}")


def _shadow_hook(ep: Episode, scan_s: float) -> Callable:
    """The ``extra`` of ``run_episode``: the shadow expert with the habits the expert policy of
    the same episode would draw (``drake_us.scan.run.add_policy``)."""
    habits: Habits = expert_habits(cohort_volunteer(ep.volunteer).bmi, seed=int(ep.seed),
                                   scan_duration_s=float(scan_s))

    def hook(builder, station, systems):
        return AddShadowExpert(builder, station, systems, habits, seed=int(ep.seed))[1]

    return hook


def run_dagger_episode(ep: Episode) -> dict:
    """One collection episode: the learned skill drives, the shadow expert labels. The benchmark
    result (scores) plus ``ticks``: the ``DaggerRecorder`` arrays (module level, picklable)."""
    if ep.policy != "skill":
        raise DaggerError(f"DAgger episodes run the skill policy, got {ep.policy!r}")
    out = run_episode(replace(ep, trace=False), extra=_shadow_hook(ep, ep.scan_s))
    out["ticks"] = out.pop("extra").arrays()
    return out


def collection_episodes(model_dir: str | Path, volunteers: Sequence[int], round_: int,
                        cfg: DaggerConfig) -> list[Episode]:
    """Round ``round_``'s episodes (see the module docstring)."""
    vols = np.asarray(sorted(set(int(v) for v in volunteers)))
    if vols.size == 0:
        raise DaggerError("DAgger: no training volunteers")
    rng = np.random.default_rng([int(cfg.seed), int(round_)])
    order = rng.permutation(vols)
    eps = []
    for j in range(cfg.episodes_per_round):
        v = int(order[j % order.size])
        pseed = DAGGER_PLACEMENT_SEED + 1000 * int(round_) + j + 100_000 * int(cfg.seed)
        reached = Reachability(v).placements(2, pseed)
        rp = reached.placements[1]
        eps.append(Episode(volunteer=v, placement=rp.placement, policy="skill",
                           seed=episode_seed(pseed, v, 1), scan_s=cfg.scan_s,
                           align_s=cfg.align_s, scenario=cfg.scenario,
                           model_dir=str(model_dir), redraws=rp.redraws, trace=False))
    return eps


def episode_nodes(result: dict, horizon: int, max_angle_deg: float | None
                  ) -> tuple[np.ndarray, np.ndarray]:
    """``(V, W)`` DAgger nodes of one collection episode: ticks in SCAN with a valid feature and
    the expert past its alignment, labelled over ``horizon`` ticks."""
    t = result["ticks"]
    usable = (t["phase"] == SCAN) & t["valid"] & (t["expert_phase"] != int(ExpertPhase.ALIGN)) \
        & np.all(np.isfinite(t["feature"]), axis=1)
    rows, W = expert_relative_targets(t["pose"][:, :4], t["expert_w"][:, :4],
                                      t["expert_w"][:, 6], np.zeros(len(usable), np.int64),
                                      horizon, usable, max_angle_deg)
    return t["feature"][rows], W


def demo_nodes(model: SkillModel, data: str | Path, split: str, max_nodes: int | None,
               log: Callable[[str], None]) -> tuple[np.ndarray, np.ndarray]:
    """The demonstrations' relative nodes ``(V, W)`` (the base model's own construction:
    ``relative_targets`` at its horizon, evenly spaced to ``max_nodes``)."""
    d = load_split_arrays(data, split, "train")
    log(f"demonstrations: {len(d.keys)} of task {split}, {d.images.shape[0]} frames; features")
    V = model.encoder.features(d.images)
    rows, W = relative_targets(d.w, d.episode, horizon_frames(model.horizon_s, d.rate_hz))
    g = evenly_spaced(rows.size, max_nodes)
    return V[rows][g], W[g]


def _resume(out: Path, fresh: dict) -> tuple[dict, DaggerNodes, Path]:
    """(log, nodes, last model) of the run in ``out``, checked against ``fresh``'s settings."""
    try:
        doc = json.loads((out / "dagger.json").read_text())
    except (OSError, ValueError) as e:
        raise DaggerError(f"--resume: {out / 'dagger.json'}: {e}") from None
    for k in ("base_model", "data", "split", "horizon_s"):
        if doc.get(k) != fresh[k]:
            raise DaggerError(f"--resume: {out} was run with {k} {doc.get(k)!r}, not "
                              f"{fresh[k]!r}")
    if not doc.get("rounds"):
        raise DaggerError(f"--resume: {out} has no finished round")
    nodes = DaggerNodes.load(out / "nodes.npz")
    if len(nodes) != doc["rounds"][-1]["nodes_dagger_total"]:
        raise DaggerError(f"--resume: {out / 'nodes.npz'} holds {len(nodes)} nodes, its log "
                          f"{doc['rounds'][-1]['nodes_dagger_total']}")
    doc["config"] = fresh["config"]
    return doc, nodes, Path(doc["rounds"][-1]["model"])


def _progress(say: Callable[[str], None], what: str, n: int, t0: float, done: int) -> None:
    say(f"{what}: {done}/{n} episodes, {time.perf_counter() - t0:.0f} s")


def run_dagger(model_dir: str | Path, data: str | Path, out: str | Path, *, split: str =
               "inter-patient", cfg: DaggerConfig = DaggerConfig(), workers: int = 1,
               log: Callable[[str], None] | None = None, resume: bool = False) -> dict:
    """DAgger rounds from the relative model in ``model_dir`` (see the module docstring).

    ``resume``: continue the run in ``out`` (its ``dagger.json`` and ``nodes.npz``, the same base
    model, data and split): rounds after its last one, up to ``cfg.rounds`` in all, from its last
    model with its nodes.

    Returns the log (also ``OUT/dagger.json``): per round the model directory, episodes (volunteer,
    case, placement, long-axis acquired, coverage, nodes) and node counts.
    """
    say = log or (lambda msg: print(f"drake-us dagger: {msg}", file=sys.stderr, flush=True))
    out = Path(out)
    base = SkillModel.load(model_dir)
    if base.target != "relative":
        raise DaggerError(f"--model {model_dir}: DAgger needs a relative-target model (drake-us "
                          f"train --target relative), this one is {base.target!r}")
    vols = sorted({v for v, _ in task_split(split).train})
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    Vd, Wd = demo_nodes(base, data, split, cfg.max_nodes, say)
    say(f"{Vd.shape[0]} demonstration nodes ({time.perf_counter() - t0:.0f} s)")
    nodes = DaggerNodes.empty(Vd.shape[1])
    doc = {"base_model": str(model_dir), "data": str(data), "split": split,
           "config": asdict(cfg), "horizon_s": base.horizon_s, "rounds": []}
    current = Path(model_dir)
    first = 1
    if resume:
        doc, nodes, current = _resume(out, doc)
        first = len(doc["rounds"]) + 1
        say(f"resuming after round {first - 1}: {len(nodes)} DAgger nodes, {current}")
    for r in range(first, cfg.rounds + 1):
        eps = collection_episodes(current, vols, r, cfg)
        period = None
        say(f"round {r}/{cfg.rounds}: {len(eps)} episodes with {current}")
        t1 = time.perf_counter()
        results = map_tasks(run_dagger_episode, eps, workers=workers, desc=f"round {r}",
                            progress=partial(_progress, say, f"round {r}", len(eps), t1))
        rec = []
        for ep, res in zip(eps, results):
            tt = res["ticks"]["time"]
            period = float(np.median(np.diff(tt))) if tt.size > 1 else 0.1
            V, W = episode_nodes(res, horizon_frames(base.horizon_s, 1.0 / period),
                                 cfg.max_angle_deg)
            nodes = nodes.extend(V, W, r, ep.volunteer, ep.case)
            ang = 2 * np.degrees(np.arccos(np.clip(np.abs(W[:, 0]), 0, 1))) if len(W) else []
            rec.append({"volunteer": ep.volunteer, "placement": ep.placement.as_dict(),
                        "long_axis_acquired": bool(res["long_axis_acquired"]),
                        "coverage": float(res["coverage"]), "nodes": int(V.shape[0]),
                        "label_angle_p50_deg": float(np.median(ang)) if len(W) else None,
                        "faults": int(res["faults"]), "wall_time_s": res["wall_time_s"]})
            say(f"round {r}: volunteer {ep.volunteer} yaw {np.degrees(ep.placement.yaw_rad):.0f}"
                f" deg: long-axis {'yes' if res['long_axis_acquired'] else 'no'}, coverage "
                f"{res['coverage']:.2f}, {V.shape[0]} nodes")
        V, W, is_d = aggregate_nodes(Vd, Wd, nodes.V, nodes.W, max_nodes=cfg.max_nodes,
                                     dagger_fraction=cfg.dagger_fraction)
        t2 = time.perf_counter()
        policy = refit_policy(base.policy, V, W)
        meta = dict(base.metadata)
        meta.update({"dagger": {"round": r, "base_model": str(model_dir), "data": str(data),
                                "split": split, "config": asdict(cfg),
                                "nodes_demo": int((~is_d).sum()), "nodes_dagger": int(is_d.sum()),
                                "nodes_dagger_total": len(nodes)},
                     "command": meta.get("command")})
        model = SkillModel(encoder=base.encoder, policy=policy, mc=None, metadata=meta,
                           target=base.target, horizon_s=base.horizon_s)
        current = out / f"round{r}"
        model.save(current)
        nodes.save(out / "nodes.npz")
        la = sum(e["long_axis_acquired"] for e in rec)
        say(f"round {r}: long-axis {la}/{len(rec)} in collection, {len(nodes)} DAgger nodes "
            f"in all; GMM refit on {int((~is_d).sum())} demonstration + {int(is_d.sum())} "
            f"DAgger nodes ({time.perf_counter() - t2:.0f} s) -> {current}")
        doc["rounds"].append({"round": r, "model": str(current), "episodes": rec,
                              "long_axis_collection": la, "nodes_dagger_total": len(nodes),
                              "fit_nodes_demo": int((~is_d).sum()),
                              "fit_nodes_dagger": int(is_d.sum()),
                              "seconds": time.perf_counter() - t1})
        (out / "dagger.json").write_text(json.dumps(doc, indent=2) + "\n")
    doc["seconds_total"] = time.perf_counter() - t0
    (out / "dagger.json").write_text(json.dumps(doc, indent=2) + "\n")
    return doc
