"""The fault campaign: many seeded runs with random fault combinations, in parallel, summarised.

``draw_runs(options)`` draws each run from ``(seed, index)`` alone: a volunteer (1..24), one to
``max_faults`` distinct kinds with start times in the run's align/scan window, the kinds'
default durations and magnitudes (``drake_us.control.faults.FAULT_KINDS``). ``run_one(spec)``
builds that run's scenario (the campaign scenario, default ``systems/faults.yaml``, plus the
run's volunteer, seed and ``faults:``), simulates it (``drake_us.faults.run``) and returns its
figures as a JSON-able dict. ``run_campaign(options)`` fans the runs out over worker processes
(``drake_us.engine.map_tasks``) — results are identical however they ran — and writes
``results.json`` (every run), ``results.md`` (per kind and overall) and, for every run whose
TRUE contact force exceeded the limit, a reproducer ``violations/run_NNN.yaml`` (the run's whole
scenario, faults included: ``drake-us faults --replay violations/run_NNN.yaml``).

Placements: with ``placements="random"`` (the default) run *i* starts from placement case
``i + 1`` of the examination benchmark's distribution (``drake_us.examination.placements``: yaw
±60°, tilt and rock ±12°, contact point within 20 mm of the scan site) drawn from the campaign
seed, the first candidate the arm reaches (IK, counted in ``placement_redraws``); with
``"nominal"`` every run starts from the station's vertical start pose at the scan site.
"""

from __future__ import annotations

import datetime as _dt
import functools
import json
import math
import os
import platform
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import yaml

from drake_us.control.faults import FAULT_KINDS
from drake_us.engine import map_tasks
from drake_us.examination.placements import Reachability, sample_placement
from drake_us.faults.detection import DETECTION
from drake_us.faults.run import build_fault_diagram, fault_run_metrics, simulate_fault_run
from drake_us.station import ScenarioError, dump_scenario, load_scenario
from drake_us.systems.config import SkillConfig
from drake_us.systems.scan import load_skill_model

#: Kinds a campaign draws from by default: every simulation kind.
DEFAULT_KINDS = tuple(FAULT_KINDS)
#: Where in a run faults may start (s of simulation time): after contact and most of the
#: alignment, early enough to act before the scan ends (faults.yaml: contact ~0.3 s, align
#: 1.5 s, scan 8 s).
DEFAULT_START_WINDOW = (1.0, 8.5)


#: Placement modes of a campaign.
PLACEMENTS = ("random", "nominal")
#: Candidates of one placement case tried before the run fails (unreachable poses).
MAX_PLACEMENT_ATTEMPTS = 20


class CampaignError(ValueError):
    """A bad campaign option; the message is one line naming it."""


@dataclass
class CampaignOptions:
    """What to run (SI units)."""

    runs: int = 100
    seed: int = 0
    #: Worker processes (None: the CPU count; 1: in this process).
    workers: int | None = None
    out_dir: str | Path = "runs/faults"
    #: Campaign scenario (file or shipped name), YAML snippet and key=value overrides.
    scenario: str = "faults"
    scenario_text: str = "{}"
    overrides: list[str] = field(default_factory=list)
    #: Skill model directory; None: the scenario's skill.model (empty: the shipped model).
    model_dir: str | None = None
    kinds: list[str] = field(default_factory=lambda: list(DEFAULT_KINDS))
    max_faults: int = 3
    volunteers: list[int] = field(default_factory=lambda: list(range(1, 25)))
    start_window_s: tuple[float, float] = DEFAULT_START_WINDOW
    #: "random": each run from its own seeded placement (module docstring); "nominal".
    placements: str = "random"
    progress: bool = True


@dataclass(frozen=True)
class RunSpec:
    """One run, fully determined: everything a worker needs (picklable)."""

    index: int
    seed: int
    volunteer: int
    faults: tuple[dict, ...]
    scenario: str
    scenario_text: str
    overrides: tuple[str, ...]
    model_dir: str | None
    #: Placement case of the examination benchmark's distribution (0: nominal), its seed.
    placement_case: int = 0
    placement_seed: int = 0


def check_options(o: CampaignOptions) -> None:
    if not (isinstance(o.runs, int) and 1 <= o.runs <= 100000):
        raise CampaignError(f"--runs must be in 1..100000, got {o.runs}")
    if not (isinstance(o.seed, int) and 0 <= o.seed < 2**32):
        raise CampaignError(f"--seed must be in 0..2^32-1, got {o.seed}")
    if o.workers is not None and not (isinstance(o.workers, int) and o.workers >= 1):
        raise CampaignError(f"--workers must be >= 1, got {o.workers}")
    unknown = [k for k in o.kinds if k not in FAULT_KINDS]
    if unknown or not o.kinds:
        raise CampaignError(f"--kinds: unknown {', '.join(unknown) or '(none given)'}; known: "
                            f"{', '.join(FAULT_KINDS)}")
    if not 1 <= o.max_faults <= len(o.kinds):
        raise CampaignError(f"--max-faults must be in 1..{len(o.kinds)}, got {o.max_faults}")
    if not o.volunteers or any(not 1 <= v <= 24 for v in o.volunteers):
        raise CampaignError(f"--volunteers must be ids in 1..24, got {o.volunteers}")
    a, b = o.start_window_s
    if not (math.isfinite(a) and math.isfinite(b) and 0 <= a < b):
        raise CampaignError(f"start window must be 0 <= start < end, got {o.start_window_s}")
    if o.placements not in PLACEMENTS:
        raise CampaignError(f"--placements must be one of {', '.join(PLACEMENTS)}, got "
                            f"{o.placements!r}")
    if o.model_dir is not None and not Path(o.model_dir).is_dir():
        raise CampaignError(f"--model {o.model_dir}: no such model directory")


def run_seed(seed: int, index: int) -> int:
    """The random_seed of run ``index`` of a campaign seeded ``seed``."""
    return int(np.random.default_rng([seed, index, 1]).integers(0, 2**31 - 1))


def draw_runs(o: CampaignOptions) -> list[RunSpec]:
    """The campaign's runs, each drawn from ``(o.seed, index)`` alone (module docstring)."""
    out = []
    kinds = list(o.kinds)
    for i in range(o.runs):
        rng = np.random.default_rng([o.seed, i])
        volunteer = int(rng.choice(o.volunteers))
        n = int(min(o.max_faults, 1 + rng.choice(3, p=[0.5, 0.3, 0.2])))
        chosen = rng.choice(len(kinds), size=n, replace=False)
        starts = np.sort(rng.uniform(*o.start_window_s, size=n))
        faults = tuple({"kind": kinds[int(k)], "start_s": round(float(s), 3)}
                       for k, s in zip(chosen, starts, strict=True))
        case = i + 1 if o.placements == "random" else 0
        out.append(RunSpec(i, run_seed(o.seed, i), volunteer, faults, o.scenario,
                           o.scenario_text, tuple(o.overrides), o.model_dir, case, o.seed))
    return out


@functools.lru_cache(maxsize=32)
def _reachability(volunteer: int) -> Reachability:
    return Reachability(volunteer)


def spec_placement(spec: RunSpec):
    """(placement, redraws): the run's placement, the first candidate of its case the arm
    reaches (``Reachability.solve``; deterministic, so workers and this process agree)."""
    if spec.placement_case == 0:
        return sample_placement(spec.placement_seed, 0), 0
    reach = _reachability(spec.volunteer)
    for attempt in range(MAX_PLACEMENT_ATTEMPTS):
        placement = sample_placement(spec.placement_seed, spec.placement_case, attempt)
        if reach.solve(placement)[1]:
            return placement, attempt
    raise CampaignError(f"run {spec.index}: volunteer {spec.volunteer}, placement case "
                        f"{spec.placement_case} unreachable in {MAX_PLACEMENT_ATTEMPTS} candidates")


def spec_scenario(spec: RunSpec, placement=None):
    """The run's scenario: the campaign's, with the run's volunteer, seed, faults and
    ``placement`` (a ``Placement``; None: the scenario's own)."""
    overrides = [*spec.overrides, f"volunteer={spec.volunteer}", f"random_seed={spec.seed}",
                 "faults=" + yaml.safe_dump(list(spec.faults), default_flow_style=True).strip(),
                 *(placement.overrides() if placement is not None else [])]
    if spec.model_dir is not None:
        overrides.append(f"skill.model={json.dumps(str(spec.model_dir))}")
    return load_scenario(spec.scenario, scenario_text=spec.scenario_text, overrides=overrides)


@functools.lru_cache(maxsize=4)
def _model(skill_model: str, torch_threads: int):
    return load_skill_model(SkillConfig(model=skill_model, torch_threads=torch_threads),
                            mc=False)


def run_scenario(scenario) -> dict:
    """Simulates one scenario (with its faults) and returns its figures (``fault_run_metrics``)."""
    model = _model(scenario.skill.model, scenario.skill.torch_threads)
    diagram, parts = build_fault_diagram(scenario, model)
    return fault_run_metrics(simulate_fault_run(diagram, parts), scenario)


def run_one(spec: RunSpec) -> dict:
    """One campaign run: its spec, figures and scenario YAML (module-level: worker-callable)."""
    placement, redraws = spec_placement(spec)
    scenario = spec_scenario(spec, placement)
    m = run_scenario(scenario)
    return {"index": spec.index, "seed": spec.seed, "volunteer": spec.volunteer,
            "fault_kinds": [f["kind"] for f in spec.faults],
            "placement": placement.as_dict(), "placement_redraws": redraws, **m,
            "scenario_yaml": dump_scenario(scenario)}


# --------------------------------------------------------------------------- summary


def _fmt(v, spec="{:.2f}") -> str:
    return "–" if v is None or (isinstance(v, float) and not math.isfinite(v)) else spec.format(v)


def summarize(runs: Sequence[dict]) -> dict:
    """Per-kind and overall figures of a campaign's runs (JSON-able)."""
    per_kind = {}
    for kind in FAULT_KINDS:
        with_kind = [r for r in runs if kind in r["fault_kinds"]]
        if not with_kind:
            continue
        recs = [f for r in with_kind for f in r["faults"] if f["kind"] == kind]
        detectable = [f for f in recs if f["detectable"]]
        lat = [f["latency_s"] for f in detectable if f["latency_s"] is not None]
        safe = [r["time_to_safe_s"] for r in with_kind if r["time_to_safe_s"] is not None]
        per_kind[kind] = {
            "runs": len(with_kind),
            "max_true_force_N": max(r["max_true_force_N"] for r in with_kind),
            "violations": sum(r["violation"] for r in with_kind),
            "detectable": len(detectable),
            "detected_in_bound": sum(f["detected"] for f in detectable),
            "latency_median_s": float(np.median(lat)) if lat else None,
            "latency_max_s": float(np.max(lat)) if lat else None,
            "latency_bound_s": recs[0]["latency_bound_s"],
            "held_or_retracted": sum(r["held"] or r["retracted"] for r in with_kind),
            "time_to_safe_median_s": float(np.median(safe)) if safe else None,
        }
    detectable = [f for r in runs for f in r["faults"] if f["detectable"]]
    return {
        "runs": len(runs),
        "violations": sum(r["violation"] for r in runs),
        "violation_runs": [r["index"] for r in runs if r["violation"]],
        "max_true_force_N": max((r["max_true_force_N"] for r in runs), default=None),
        "detectable_faults": len(detectable),
        "detected_in_bound": sum(f["detected"] for f in detectable),
        "missed": [{"run": r["index"], "kind": f["kind"], "reported": f["reported"],
                    "latency_s": f["latency_s"]}
                   for r in runs for f in r["faults"] if f["detectable"] and not f["detected"]],
        "unfinished_runs": [r["index"] for r in runs if not r["finished"]],
        "per_kind": per_kind,
    }


def markdown(summary: dict, meta: dict) -> str:
    """``results.md``: the command, machine and date, then the per-kind table."""
    s = summary
    lines = [
        "# Fault campaign", "",
        f"Command: `{meta['command']}`  ",
        f"Machine: {meta['machine']}  ",
        f"Date: {meta['date']}  ",
        f"Wall time: {meta['wall_time_s']:.0f} s with {meta['workers']} worker(s)", "",
        f"**{s['violations']} of {s['runs']} runs** had a true contact force above the limit "
        f"(max {_fmt(s['max_true_force_N'])} N over all runs); "
        f"**{s['detected_in_bound']} of {s['detectable_faults']}** detectable faults were "
        "reported by the supervisor within their documented latency.", "",
        "| kind | runs | max true force (N) | violations | detected / detectable | latency "
        "median / max (s) | bound (s) | held or retracted | time to safe, median (s) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for kind, k in s["per_kind"].items():
        det = f"{k['detected_in_bound']} / {k['detectable']}" if kind in DETECTION else "–"
        lines.append(
            f"| {kind} | {k['runs']} | {_fmt(k['max_true_force_N'])} | {k['violations']} | "
            f"{det} | {_fmt(k['latency_median_s'], '{:.3f}')} / "
            f"{_fmt(k['latency_max_s'], '{:.3f}')} | {_fmt(k['latency_bound_s'], '{:.3f}')} | "
            f"{k['held_or_retracted']} | {_fmt(k['time_to_safe_median_s'])} |")
    if s["violation_runs"]:
        lines += ["", "Violations (reproducers in `violations/`): runs "
                  + ", ".join(str(i) for i in s["violation_runs"])]
    if s["missed"]:
        lines += ["", "Detectable faults not reported within their bound:"]
        lines += [f"- run {m['run']}: {m['kind']} (reported {m['reported']}, latency "
                  f"{_fmt(m['latency_s'], '{:.3f}')} s)" for m in s["missed"]]
    if s["unfinished_runs"]:
        lines += ["", "Runs that did not reach DONE in time: "
                  + ", ".join(str(i) for i in s["unfinished_runs"])]
    return "\n".join(lines) + "\n"


def machine_description() -> str:
    return f"{platform.machine()} {os.cpu_count()} CPU(s), {platform.system()}, Python " \
        f"{platform.python_version()}"


def run_campaign(o: CampaignOptions, out=sys.stderr, command: str = "") -> dict:
    """Runs the campaign, writes the results; returns ``{"summary", "runs", "files"}``."""
    check_options(o)
    specs = draw_runs(o)
    try:  # fail on a bad scenario here, in one line, not in every worker
        spec_scenario(specs[0])
    except ScenarioError as e:
        raise CampaignError(f"--scenario {o.scenario}: {e}") from None
    out_dir = Path(o.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()

    def report(done: int) -> None:
        if o.progress:
            el = time.perf_counter() - t0
            print(f"faults: {done}/{len(specs)} runs, {el:.0f} s", file=out, flush=True)

    runs = map_tasks(run_one, specs, workers=o.workers, desc="faults", progress=report)
    wall = time.perf_counter() - t0
    summary = summarize(runs)
    meta = {"command": command or "drake-us faults", "machine": machine_description(),
            "date": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
            "wall_time_s": wall, "workers": o.workers or "cpu count",
            "options": {k: (list(v) if isinstance(v, tuple) else v)
                        for k, v in asdict(o).items() if k != "progress"}}
    meta["options"]["out_dir"] = str(o.out_dir)
    files = {}
    vdir = out_dir / "violations"
    for r in runs:
        if r["violation"]:
            vdir.mkdir(exist_ok=True)
            p = vdir / f"run_{r['index']:03d}.yaml"
            p.write_text(f"# fault campaign seed {o.seed}, run {r['index']}: max true force "
                         f"{r['max_true_force_N']:.2f} N > {r['force_limit_N']:.0f} N\n"
                         + r["scenario_yaml"])
            files[f"violation_{r['index']}"] = p
    slim = [{k: v for k, v in r.items() if k != "scenario_yaml"} for r in runs]
    files["json"] = out_dir / "results.json"
    files["json"].write_text(json.dumps({"meta": meta, "summary": summary, "runs": slim},
                                        indent=1, default=str) + "\n")
    files["markdown"] = out_dir / "results.md"
    files["markdown"].write_text(markdown(summary, meta))
    return {"summary": summary, "runs": slim, "files": files, "meta": meta}
