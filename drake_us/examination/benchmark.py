"""The examination benchmark: episodes of volunteer × placement × policy, run in the Drake loop
and scored from the simulator's ground truth (issue 12, section 1).

An ``Episode`` is one closed-loop scan: a volunteer, a start placement (case ``i`` of
``Reachability(volunteer).placements(n, seed)``: unreachable candidates are redrawn and counted)
and a policy (``drake_us.scan.run.POLICIES``: the learned skill, the Monte-Carlo baseline, the
expert sonographer, hold-still). ``run_episode(episode)`` (module level, picklable) builds the
closed loop with ``drake_us.scan.run``'s pieces (``add_policy`` through ``build_scan_diagram``
with its ``EpisodeRecorder``), simulates it, scores it with ``EpisodeScorer`` and returns a plain
dict. Everything random in an episode comes from its ``seed``, a function of the benchmark seed,
the volunteer and the placement case only: the policies of one (volunteer, case) meet the same
station noise, and an episode gives the same result in this process, a worker process or a Dask
worker.

``run_benchmark(plan)`` fans the episodes out with ``drake_us.engine.map_tasks`` and aggregates
per policy (and split) with ``drake_us.views.aggregate``; ``format_results`` writes
one table with the policies side by side.

Presets (``PRESETS``): ``tiny`` (CI: one volunteer, one placement, two policies, 1.5 s scans on
the CI station), ``quick`` (a few minutes on 2 cores), ``full`` (all 24 volunteers, 10 placements
each, 60 s scans; the cost is in docs/examination.md).
"""

from __future__ import annotations

import json
import math
import os
import platform
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from drake_us.anatomy import make_patient
from drake_us.cohort import CohortError, check_volunteer_id
from drake_us.demos.dataset import DatasetError
from drake_us.demos.splits import task_split
from drake_us.engine import map_tasks
from drake_us.examination.placements import Placement, PlacementError, Reachability
from drake_us.geometry import quat_geodesic_deg
from drake_us.resources import ResourceError, default_model_dir, examination_model_dir
from drake_us.scan.metrics import distribution_distance, scan_metrics
from drake_us.scan.recording import logs_to_arrays
from drake_us.scan.run import (
    DEFAULT_DEMOS,
    MODEL_POLICIES,
    POLICIES,
    ScanOptions,
    build_scan_diagram,
    demo_w,
    scenario_overrides,
    simulate_scan,
)
from drake_us.skills import ModelLoadError
from drake_us.station import ScenarioError, load_scenario
from drake_us.systems.scan import load_skill_model
from drake_us.views import (
    EpisodeRun,
    EpisodeScorer,
    EpisodeScores,
    ViewScore,
    aggregate,
    format_table,
    long_axis_reference,
    plane_coverage,
)

#: The inter-patient split's test volunteers (never in the inter-patient model's training).
INTER_PATIENT_TEST = tuple(sorted({v for v, _ in task_split("inter-patient").test}))
#: Per-episode figures beside the ground-truth scores (``EpisodeScores.extras``).
EXTRAS = ("force_rmse_N", "max_force_N", "faults", "w_energy_distance")
#: Columns of the table after the scores.
TABLE_EXTRAS = ("force_rmse_N", "max_force_N", "faults", "w_energy_distance")
#: Results fields that depend on the machine, not on the episode (left out of comparisons).
TIMING_KEYS = ("wall_time_s", "cpu_time_s", "sim_time_s")


class BenchmarkError(ValueError):
    """A bad preset, policy, volunteer or option of the benchmark; one line naming it."""


@dataclass(frozen=True)
class Preset:
    """A named set of episodes and run settings (SI units).

    ``cases``: the placement cases of each volunteer (0: nominal); ``scenario`` and ``overrides``:
    the station scenario (``drake_us.station.load_scenario``) and its ``--set`` overrides.
    """

    name: str
    volunteers: tuple[int, ...]
    cases: tuple[int, ...]
    policies: tuple[str, ...]
    scan_s: float
    align_s: float = 4.0
    scenario: str = "sim"
    overrides: tuple[str, ...] = ()
    description: str = ""


#: The shipped examination skill's policy name: ``skill:examination`` runs
#: ``drake_us.resources.examination_model_dir()`` (a named model every plan has unless
#: ``--models examination=DIR`` replaces it); plain ``skill`` is the paper's shipped default.
EXAMINATION_POLICY = "skill:examination"

PRESETS: dict[str, Preset] = {
    "tiny": Preset("tiny", (13,), (1,), ("hold", "expert"), scan_s=1.5, align_s=0.5,
                   scenario="ci", description="CI: 2 episodes (one placement, hold and expert), "
                   "1.5 s scans on the CI station"),
    "quick": Preset("quick", (13, 23), (0, 1), ("hold", "skill", EXAMINATION_POLICY, "expert"),
                    scan_s=20.0, align_s=2.0, scenario="ci",
                    description="2 volunteers (13; 23 of the inter-patient test) x 2 placements "
                    "(nominal, case 1) x 4 policies, 20 s scans on the CI station"),
    "full": Preset("full", tuple(range(1, 25)), tuple(range(10)),
                   ("hold", "skill", "mc", EXAMINATION_POLICY, "expert"), scan_s=60.0,
                   align_s=4.0, scenario="sim",
                   description="all 24 volunteers x 10 placements (nominal + 9 seeded) x 5 "
                   "policies, 60 s scans on the simulation station; intra-patient (1-22) and "
                   "inter-patient test (23, 24) reported apart"),
}


def split_of(volunteer: int) -> str:
    """``inter-patient-test`` for volunteers 23, 24 (unseen by the inter-patient model), else
    ``intra-patient`` (volunteers whose other demonstrations the models train on)."""
    return "inter-patient-test" if int(volunteer) in INTER_PATIENT_TEST else "intra-patient"


@dataclass(frozen=True)
class Episode:
    """One closed-loop scan of the benchmark (picklable; see the module docstring).

    ``placement`` is the reached candidate of case ``placement.index`` (``redraws`` candidates
    before it were unreachable); ``seed`` seeds the station, the expert's habits and the MC draws.
    """

    volunteer: int
    placement: Placement
    policy: str
    seed: int
    scan_s: float
    align_s: float = 4.0
    scenario: str = "sim"
    overrides: tuple[str, ...] = ()
    model_dir: str | None = None
    demos_data: str | None = None
    redraws: int = 0
    #: Keep per-frame traces and the best frame for the pictures (in ``result["trace"]``).
    trace: bool = True

    @property
    def case(self) -> int:
        return int(self.placement.index)

    @property
    def key(self) -> tuple[int, int, str]:
        return (self.volunteer, self.case, self.policy)

    def __repr__(self) -> str:  # the engine names failing tasks by repr
        return (f"Episode(volunteer={self.volunteer}, case={self.case}, policy={self.policy!r}, "
                f"seed={self.seed})")


def episode_seed(seed: int, volunteer: int, case: int) -> int:
    """The station/expert/MC seed of (volunteer, case) under benchmark ``seed`` (same for every
    policy, so policies meet the same noise)."""
    return int(np.random.SeedSequence([int(seed), int(volunteer), int(case)])
               .generate_state(1)[0] & 0x7FFFFFFF)


@dataclass
class Plan:
    """The episodes of one benchmark run and how they were drawn."""

    preset: Preset
    seed: int
    episodes: list[Episode] = field(default_factory=list)
    #: Unreachable placement candidates per volunteer: [(case, attempt), ...].
    unreachable: dict[int, list[tuple[int, int]]] = field(default_factory=dict)


def base_policy(policy: str) -> str:
    """The wiring of a policy name: ``skill:NAME`` (a named model, ``make_plan(models=)``) is
    ``skill``, ``mc:NAME`` is ``mc``; the plain names are themselves."""
    return policy.split(":", 1)[0]


def check_policies(policies: Sequence[str], where: str = "--policies",
                   models: dict[str, str] | None = None) -> tuple[str, ...]:
    """The policy names, checked: ``POLICIES``, or ``skill:NAME`` / ``mc:NAME`` for a name of
    ``models`` (``mc:NAME`` only for a model with an MC baseline, ``mc.npz``)."""
    out = tuple(p.strip() for p in policies if p.strip())
    models = models or {}

    def ok(p: str) -> bool:
        if ":" not in p:
            return p in POLICIES
        base, name = p.split(":", 1)
        return base in MODEL_POLICIES and name in models and (
            base != "mc" or (Path(models[name]) / "mc.npz").is_file())

    bad = [p for p in out if not ok(p)]
    if bad or not out:
        named = [f"{b}:{n}" for b in MODEL_POLICIES for n in models if ok(f"{b}:{n}")]
        raise BenchmarkError(f"{where}: unknown policy {', '.join(map(repr, bad)) or '(none)'}; "
                             f"choose from {', '.join([*POLICIES, *named])}"
                             + (" (skill:NAME needs --models NAME=DIR)"
                                if any(":" in b for b in bad) else ""))
    if len(set(out)) != len(out):
        raise BenchmarkError(f"{where}: a policy is named twice ({', '.join(out)})")
    return out


def get_preset(name: str) -> Preset:
    try:
        return PRESETS[name]
    except KeyError:
        raise BenchmarkError(f"--preset {name!r}: choose from {', '.join(PRESETS)}") from None


def make_plan(preset: Preset | str, *, policies: Sequence[str] | None = None, seed: int = 0,
              volunteers: Sequence[int] | None = None, cases: Sequence[int] | None = None,
              scan_s: float | None = None, model_dir: str | Path | None = None,
              demos_data: str | Path | None = None, trace: bool = True,
              models: dict[str, str | Path] | None = None,
              overrides: Sequence[str] = ()) -> Plan:
    """The episodes of ``preset`` (options override its fields), placements drawn and checked
    for reach (Drake IK) here: volunteer-major, then case, then policy.

    ``overrides``: ``KEY=VALUE`` scenario overrides (``--set``) after the preset's own, for
    every episode (e.g. ``controller.supervisor.max_tilt_deg=40``).

    ``models``: named model directories; a policy ``skill:NAME`` (or ``mc:NAME``) runs the
    skill (MC) of ``models[NAME]``, so several models sit side by side in one run; plain
    ``skill`` runs ``model_dir`` (default: the shipped model)."""
    p = get_preset(preset) if isinstance(preset, str) else preset
    models = {str(k): str(v) for k, v in (models or {}).items()}
    if "examination" not in models:
        try:
            models["examination"] = str(examination_model_dir())
        except ResourceError:  # an install without it: skill:examination is unknown
            pass
    for name, d in models.items():
        if not name or ":" in name or "," in name or "/" in name:
            raise BenchmarkError(f"--models: bad model name {name!r} (letters, digits, -, _)")
        if not Path(d).is_dir():
            raise BenchmarkError(f"--models {name}={d}: no such model directory")
    pols = check_policies(policies if policies is not None else p.policies, models=models)
    vols = tuple(volunteers) if volunteers is not None else p.volunteers
    for v in vols:
        try:
            check_volunteer_id(v, "--volunteers")
        except CohortError as e:
            raise BenchmarkError(str(e)) from None
    cs = tuple(cases) if cases is not None else p.cases
    if not cs or any(isinstance(c, bool) or int(c) != c or c < 0 for c in cs):
        raise BenchmarkError(f"--cases {cs}: integers >= 0")
    if isinstance(seed, bool) or int(seed) != seed or seed < 0:
        raise BenchmarkError(f"--seed {seed}: an integer >= 0")
    scan = float(p.scan_s if scan_s is None else scan_s)
    if not (math.isfinite(scan) and 0 < scan <= 600):
        raise BenchmarkError(f"--scan-s {scan}: must be in (0, 600] s")
    if model_dir is not None and not Path(model_dir).is_dir():
        raise BenchmarkError(f"--model {model_dir}: no such model directory")
    demos = _demos_path(demos_data)
    for o in overrides:
        if not isinstance(o, str) or "=" not in o or not o.partition("=")[0].strip():
            raise BenchmarkError(f"--set {o!r}: expected KEY=VALUE")
    p = replace(p, policies=pols, volunteers=vols, cases=cs, scan_s=scan,
                overrides=(*p.overrides, *overrides))
    plan = Plan(p, int(seed))
    for v in vols:
        try:
            reached = Reachability(v).placements(max(cs) + 1, int(seed))
        except PlacementError as e:
            raise BenchmarkError(f"placements: {e}") from None
        plan.unreachable[v] = list(reached.unreachable)
        for c in cs:
            rp = reached.placements[c]
            for pol in pols:
                plan.episodes.append(Episode(
                    volunteer=int(v), placement=rp.placement, policy=pol,
                    seed=episode_seed(seed, v, c), scan_s=scan, align_s=p.align_s,
                    scenario=p.scenario, overrides=p.overrides,
                    model_dir=(models[pol.split(":", 1)[1]] if ":" in pol else
                               str(default_model_dir()) if model_dir is None else
                               str(model_dir)),
                    demos_data=None if demos is None else str(demos), redraws=rp.redraws,
                    trace=trace))
    return plan


def _demos_path(demos_data: str | Path | None) -> Path | None:
    if demos_data is not None:
        d = Path(demos_data)
        if not d.is_file():
            raise BenchmarkError(f"--demos-data {demos_data}: no such file")
        return d
    return DEFAULT_DEMOS if DEFAULT_DEMOS.is_file() else None


# ------------------------------------------------------------------------------- one episode

#: Per-process caches (a worker runs many episodes): skill models by directory, scorers by
#: volunteer, demonstrations by (file, volunteer). Their contents are deterministic.
_MODELS: dict[tuple[str, bool], object] = {}
_SCORERS: dict[int, EpisodeScorer] = {}
_DEMOS: dict[tuple[str, int], list[np.ndarray]] = {}


def _model(scenario, mc: bool = True):
    key = (str(scenario.skill.model or ""), mc)
    if key not in _MODELS:
        try:
            _MODELS[key] = load_skill_model(scenario.skill, mc=mc)
        except ModelLoadError as e:
            raise BenchmarkError(f"--model: {e}") from None
    return _MODELS[key]


def _scorer(volunteer: int) -> EpisodeScorer:
    if volunteer not in _SCORERS:
        _SCORERS[volunteer] = EpisodeScorer(make_patient(volunteer),
                                            reference=long_axis_reference(volunteer))
    return _SCORERS[volunteer]


def _demos(path: str, volunteer: int) -> list[np.ndarray]:
    key = (path, volunteer)
    if key not in _DEMOS:
        try:
            _DEMOS[key] = demo_w(path, volunteer)
        except DatasetError as e:
            raise BenchmarkError(f"--demos-data: {e}") from None
    return _DEMOS[key]


def scan_options(ep: Episode) -> ScanOptions:
    """The ``drake_us.scan.run`` options of an episode (no outputs written, no viewer)."""
    return ScanOptions(
        volunteer=ep.volunteer, duration_s=ep.scan_s, align_s=ep.align_s, scenario=ep.scenario,
        overrides=[*ep.overrides, f"random_seed={int(ep.seed)}"], model_dir=ep.model_dir,
        out_dir="unused", headless=True, meshcat=False, video=False, progress=False,
        policy=base_policy(ep.policy), placement=ep.placement.overrides(),
        demos_data=ep.demos_data)


def run_episode(ep: Episode, extra=None) -> dict:
    """Builds, simulates and scores one episode; a plain dict (JSON-ready except ``trace``).

    ``extra(builder, station, systems)``: more systems for the diagram
    (``build_scan_diagram``'s ``extra``; e.g. DAgger's shadow expert); what it returned is
    ``result["extra"]`` (then the result is for this process only).

    Keys: the episode (volunteer, case, policy, seed, split, placement in degrees/mm, redraws),
    the scores (``EpisodeScores.as_dict``: long-axis/short-axis acquired, time, longest hold,
    coverage), ``force_rmse_N`` (true normal force vs the MPC's target over the scan),
    ``max_force_N`` (true, ``ft.wrench_T_true``, whole run), ``faults`` (count) and
    ``fault_names``, ``w_energy_distance`` / ``w_reference_between_demos`` (NaN without
    demonstrations), ``finished``, timing (``sim_time_s``, ``wall_time_s``, ``cpu_time_s``) and,
    if ``ep.trace``, ``trace``: per-frame arrays for the pictures.
    """
    if base_policy(ep.policy) not in POLICIES:
        raise BenchmarkError(f"episode policy {ep.policy!r}: choose from {', '.join(POLICIES)}")
    opts = scan_options(ep)
    try:
        scenario = load_scenario(opts.scenario, scenario_text=opts.scenario_text,
                                 overrides=scenario_overrides(opts))
    except ScenarioError as e:
        raise BenchmarkError(f"scenario {opts.scenario}: {e}") from None
    scenario.meshcat.enabled = False
    base = base_policy(ep.policy)
    model = _model(scenario, mc=base == "mc") if base in MODEL_POLICIES else None
    diagram, parts = build_scan_diagram(scenario, model, opts, episode_recorder=True,
                                        extra=extra)
    timing = simulate_scan(diagram, parts, scenario, opts)
    control = logs_to_arrays(parts["sinks"], timing["context"])
    control["policy_fz"] = np.asarray(control["policy_wrench"])[:, 2]
    control["quat"] = np.asarray(control["pose"])[:, :4]
    sup = scenario.controller.supervisor
    m = scan_metrics(control, parts["recorder"].arrays(), contact_force_N=sup.contact_lost_force,
                     fz_clip=(sup.contact_force, sup.force_limit - sup.force_margin))
    faults = sorted({e.fault.name for e in parts["systems"].controller.events
                     if e.fault.name != "NONE"})
    run = EpisodeRun(**parts["episode_recorder"].arrays())
    scorer = _scorer(ep.volunteer)
    dist, ref = float("nan"), float("nan")
    if ep.demos_data is not None:
        demos = _demos(ep.demos_data, ep.volunteer)
        scan = np.round(np.asarray(control["phase"])) == 2
        step = max(1, int(round(parts["systems"].policy.period_s
                                / scenario.controller.period_s)))
        w_loop = np.concatenate([control["quat"], control["wrench"]], axis=1)[scan][::step]
        if demos and len(w_loop) >= 2:
            dd = distribution_distance(w_loop, demos)
            dist, ref = float(dd["energy_distance"]), float(dd["reference_between_demos"])
    extras = {"force_rmse_N": m["force_rmse_N"], "max_force_N": m["max_force_N"],
              "faults": float(len(faults)), "w_energy_distance": dist}
    scores = scorer.score(run, extras)
    out = {"volunteer": ep.volunteer, "case": ep.case, "policy": ep.policy, "seed": ep.seed,
           "split": split_of(ep.volunteer), "placement": ep.placement.as_dict(),
           "redraws": ep.redraws, "scan_s": ep.scan_s, **scores.as_dict(),
           "faults": len(faults), "fault_names": faults, "w_reference_between_demos": ref,
           "force_limit_N": float(sup.force_limit), "finished": bool(timing["finished"]),
           "sim_time_s": timing["sim_time_s"], "wall_time_s": timing["wall_time_s"],
           "cpu_time_s": timing["cpu_time_s"]}
    if ep.trace:
        out["trace"] = episode_trace(run, scorer)
    if extra is not None:
        out["extra"] = parts["extra"]
    return out


def episode_trace(run: EpisodeRun, scorer: EpisodeScorer) -> dict[str, np.ndarray]:
    """Scan-phase arrays for the pictures: ``time_s`` (from the scan start), ``angle_deg``
    (probe orientation from its scan-start orientation), ``force_N``, ``kidney_fraction``, the
    best frame (largest kidney fraction; ``best_image`` re-rendered at its pose and force, and
    ``best_labels``) and ``covered`` (the kidney voxels a scan-phase plane covered, packed
    bits of ``scorer.voxels_S``'s order)."""
    scan = run.scan
    if not scan.any():
        return {}
    feat = scorer.frame_features(run)
    t = run.time_s[scan]
    q = run.pose_S[scan, :4]
    kf = feat["kidney_fraction"][scan]
    i = int(np.argmax(kf))
    pose = run.pose_S[scan][i]
    force = run.normal_force_N[scan]
    image, _ = scorer.reference.renderer.render_batch(pose[None, :4], pose[None, 4:],
                                                      force[i:i + 1])
    c = scorer.config
    cov = scan & (run.normal_force_N >= c.coverage_min_force_N)
    covered = plane_coverage(scorer.voxels_S, run.pose_S[cov], scorer.probe,
                             c.slice_half_thickness_m)
    return {"time_s": t - t[0], "angle_deg": quat_geodesic_deg(q, np.broadcast_to(q[0], q.shape)),
            "force_N": force, "kidney_fraction": kf, "best_index": np.int64(i),
            "best_image": np.asarray(image[0], dtype=np.uint8),
            "best_labels": np.asarray(run.labels[scan][i], dtype=np.uint8),
            "covered": np.packbits(covered)}


# ------------------------------------------------------------------------------- the run


def episode_scores(result: dict) -> EpisodeScores:
    """An ``EpisodeScores`` back from a ``run_episode`` result (for ``aggregate``)."""
    def view(prefix):
        return ViewScore(bool(result[f"{prefix}_acquired"]), float(result[f"{prefix}_time_s"]),
                         float(result[f"{prefix}_longest_hold_s"]), int(result[f"{prefix}_frames"]))

    return EpisodeScores(view("long_axis"), view("short_axis"), float(result["coverage"]),
                         int(result["n_frames"]), int(result["n_scan_frames"]),
                         {k: float(result[k]) for k in EXTRAS})


def aggregate_results(results: Sequence[dict], policies: Sequence[str]) -> dict[str, list[dict]]:
    """{group: [row per policy]}: ``all`` and, when both occur, each split."""
    groups = {"all": list(results)}
    splits = sorted({r["split"] for r in results})
    if len(splits) > 1:
        for s in splits:
            groups[s] = [r for r in results if r["split"] == s]
    return {g: [aggregate(p, [episode_scores(r) for r in rs if r["policy"] == p])
                for p in policies if any(r["policy"] == p for r in rs)]
            for g, rs in groups.items()}


def format_results(rows: dict[str, list[dict]]) -> str:
    """The Markdown table(s) of ``aggregate_results``: one per group, policies side by side."""
    parts = []
    for g, rs in rows.items():
        if len(rows) > 1:
            parts.append(f"**{g}**\n")
        parts.append(format_table(rs, TABLE_EXTRAS))
        parts.append("")
    return "\n".join(parts).rstrip() + "\n"


def run_benchmark(plan: Plan, *, workers: int | None = 1, address: str | None = None,
                  progress: bool | Callable[[int], None] = False) -> list[dict]:
    """``run_episode`` over the plan's episodes (``drake_us.engine.map_tasks``), in order."""
    return map_tasks(run_episode, plan.episodes, workers=workers, address=address,
                     desc="examine", progress=progress)


def strip_timing(result: dict) -> dict:
    """The result without the machine-dependent timing and the trace (for comparisons)."""
    return {k: v for k, v in result.items() if k not in TIMING_KEYS and k != "trace"}


def results_document(plan: Plan, results: Sequence[dict], *, command: str,
                     wall_time_s: float, workers: int | None, address: str | None) -> dict:
    """results.json: command, machine, date, preset, every episode (no traces), the rows."""
    rows = aggregate_results(results, plan.preset.policies)
    cpu = [r["cpu_time_s"] for r in results]
    return {
        "command": command,
        "machine": {"platform": platform.platform(), "processor": platform.processor(),
                    "python": platform.python_version(), "cpus": _cpu_count()},
        "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "preset": asdict(plan.preset), "seed": plan.seed, "workers": workers,
        "address": address, "wall_time_s": wall_time_s,
        "episodes_per_hour": 3600.0 * len(results) / max(wall_time_s, 1e-9),
        "episode_cpu_time_s_mean": float(np.mean(cpu)) if cpu else float("nan"),
        "unreachable": {str(v): u for v, u in plan.unreachable.items()},
        "episodes": [{k: v for k, v in r.items() if k != "trace"} for r in results],
        "aggregate": rows,
        "table": format_results(rows),
    }


def _cpu_count() -> int:
    return os.cpu_count() or 1


def write_json(path: Path, doc: dict) -> Path:
    """Writes ``doc`` (NaN as null) atomically."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(_jsonable(doc), indent=2) + "\n")
    tmp.replace(path)
    return path


def _jsonable(o):
    if isinstance(o, dict):
        return {str(k): _jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_jsonable(v) for v in o]
    if isinstance(o, (np.floating, float)):
        return float(o) if math.isfinite(o) else None
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, np.bool_):
        return bool(o)
    if isinstance(o, np.ndarray):
        return _jsonable(o.tolist())
    return o


__all__ = ["BenchmarkError", "Episode", "PRESETS", "Plan", "Preset",
           "aggregate_results", "episode_seed", "format_results", "make_plan", "run_benchmark",
           "run_episode", "split_of"]
