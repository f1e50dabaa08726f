"""The closed-loop scan: station + skill model + controller, simulated, recorded and scored.

``run_scan(ScanOptions(...))`` builds the diagram (``MakeScanStation`` +
``AddSkillScanController`` + loggers + frame recorder), runs approach → align → scan (the policy in
the loop for ``duration_s``) → retract, writes the outputs to ``out_dir`` and returns a
``ScanResult``. ``main(argv)`` is the command line of ``sims/run_scan.py`` (``add_arguments`` /
``run_args`` give the same options to ``drake-us scan``).

The settings come from one typed scenario (``drake_us.station.load_scenario``): the command-line
options are overrides of it (``--duration`` is ``controller.supervisor.scan_duration``,
``--align`` ``controller.supervisor.align_duration``, ``--model`` ``skill.model``), and the
diagram is built with ``AddSkillScanController(..., scenario=scenario)`` as a composing project
would.

Outputs in ``out_dir``: ``timeseries.h5`` (``drake_us.scan.outputs``), ``frames.mp4``,
``force.png``, ``orientation.png``, ``metrics.json`` (``drake_us.scan.metrics``), ``events.json``
(supervisor transitions and faults) and, with Meshcat, ``meshcat.html`` (the recorded
animation; live runs also print the viewer's URL).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from dataclasses import asdict as dc_asdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from drake_us.anatomy import make_patient
from drake_us.arm import default_arm_positions, make_arm_plant
from drake_us.checks import MAX_REALTIME_RATE, MAX_SCAN_DURATION_S, check_range, user_error_message
from drake_us.cohort import CohortError, check_volunteer_id, volunteer
from drake_us.control import Phase
from drake_us.demos.dataset import DatasetError, DemoDataset
from drake_us.demos.placements import sample_placement_values
from drake_us.resources import SHIPPED_MODELS
from drake_us.scan.metrics import distribution_distance, scan_metrics
from drake_us.scan.outputs import plot_tracking, write_metrics, write_timeseries
from drake_us.scan.recording import FrameRecorder, add_scan_loggers, logs_to_arrays
from drake_us.skills import ModelLoadError
from drake_us.station import (
    MakeScanStation,
    ScenarioError,
    dump_scenario,
    load_scenario,
    seed_station_context,
)
from drake_us.station.visualization import make_meshcat, save_recording
from drake_us.systems.controller import DIAGNOSTICS
from drake_us.systems.episode_recorder import EpisodeRecorder
from drake_us.systems.expert import AddExpertScanController, expert_habits
from drake_us.systems.policies import AddMcScanController, ConstantPolicySystem
from drake_us.systems.scan import (
    AddScanController,
    AddSkillScanController,
    load_skill_model,
    resolve_model_dir,
    start_orientation,
    station_image_period,
    station_scan_frame,
)
from drake_us.views import EpisodeRun, EpisodeScorer

#: The demonstrations for the distribution distance, if present (relative to the working
#: directory: where ``drake-us dataset generate --out data/benchmark.h5`` writes them).
DEFAULT_DEMOS = Path("data") / "benchmark.h5"
#: Demonstration frames before this time (s) are the protocol's vertical alignment (3–5 s);
#: the distribution distance compares the closed-loop scan phase with the rest.
DEMO_ALIGN_S = 5.0
#: The largest plant time step (s) at which the closed loop was measured free of force chatter.
MAX_CLEAN_TIME_STEP_S = 0.005


class ScanError(ValueError):
    """A bad option or input of the scan run; the message is one line naming what and where."""


@dataclass
class ScanOptions:
    """What to run (SI units)."""

    volunteer: int = 13
    #: Length of the SCAN phase (s).
    duration_s: float = 60.0
    #: Scenario file or name of a shipped one, and dotted key=value overrides.
    scenario: str = "sim"
    scenario_text: str = "{}"
    overrides: list[str] = field(default_factory=list)
    #: Skill model directory; None: the scenario's ``skill.model`` (empty: the shipped model).
    model_dir: str | Path | None = None
    out_dir: str | Path = "runs/scan"
    #: Headless: no live viewer; with Meshcat on, the run is recorded to meshcat.html.
    headless: bool = False
    #: Use Meshcat at all (also needs the scenario's meshcat.enabled).
    meshcat: bool = True
    #: Hold vertical for this long after contact (s); the demonstrations start with 3–5 s.
    align_s: float = 4.0
    #: Demonstrations for the distribution distance; None: data/benchmark.h5 if present.
    demos_data: str | Path | None = None
    video: bool = True
    #: Simulator target realtime rate (0: as fast as possible).
    realtime_rate: float = 0.0
    progress: bool = True
    #: Which policy drives the controller (``POLICIES``): the learned skill by default.
    policy: str = "skill"
    #: Start placement (``--placement``), as scenario overrides (``placement.*``); empty: the
    #: scenario's (default the vertical start pose at the scan site).
    placement: list[str] = field(default_factory=list)


@dataclass
class ScanResult:
    metrics: dict
    out_dir: Path
    files: dict[str, Path]
    events: list[dict]
    notes: list[str]


# ------------------------------------------------------------------------------- validation


def _check_options(o: ScanOptions) -> None:
    """Every option and input file, before anything is built, simulated or written."""

    try:
        check_volunteer_id(o.volunteer, "--volunteer")
    except CohortError as e:
        raise ScanError(str(e)) from None
    check_range(o.duration_s, "--duration", 0.0, MAX_SCAN_DURATION_S, unit="s", lo_open=True,
                error=ScanError)
    check_range(o.align_s, "--align", 0.0, 60.0, unit="s", lo_open=True, error=ScanError)
    check_range(o.realtime_rate, "--realtime-rate", 0.0, MAX_REALTIME_RATE, error=ScanError)
    if o.model_dir is not None and not resolve_model_dir(str(o.model_dir)).is_dir():
        raise ScanError(f"--model {o.model_dir}: no such model directory (or shipped model: "
                        f"{', '.join(SHIPPED_MODELS)})")
    if o.policy not in POLICIES:
        raise ScanError(f"--policy {o.policy!r}: one of {', '.join(POLICIES)}")
    out = Path(o.out_dir)
    if out.exists() and not out.is_dir():
        raise ScanError(f"--out {out}: exists and is not a directory")
    existing = next((p for p in (out, *out.parents) if p.exists()), None)
    if existing is not None and not os.access(existing, os.W_OK | os.X_OK):
        raise ScanError(f"--out {out}: {existing} is not writable")
    demos = Path(o.demos_data) if o.demos_data is not None else (
        DEFAULT_DEMOS if DEFAULT_DEMOS.is_file() else None)
    if o.demos_data is not None and not demos.is_file():
        raise ScanError(f"--demos-data {o.demos_data}: no such file")
    if demos is not None:
        # Read (and value-check) the volunteer's demonstrations now: a corrupt file must fail
        # before the simulation, not after it.
        try:
            demo_w(demos, int(o.volunteer))
        except DatasetError as e:
            flag = "--demos-data" if o.demos_data is not None else "--demos-data (default)"
            raise ScanError(f"{flag}: {e}") from None


def scenario_overrides(o: ScanOptions) -> list[str]:
    """The scenario overrides the options stand for (after the user's own ``--set``)."""
    out = [*o.overrides, *o.placement, f"volunteer={int(o.volunteer)}",
           f"controller.supervisor.scan_duration={float(o.duration_s)!r}",
           f"controller.supervisor.align_duration={float(o.align_s)!r}"]
    if o.model_dir is not None:
        out.append(f"skill.model={json.dumps(str(o.model_dir))}")
    return out


def _load_scenario(o: ScanOptions):
    try:
        return load_scenario(o.scenario, scenario_text=o.scenario_text,
                             overrides=scenario_overrides(o))
    except ScenarioError as e:
        raise ScanError(f"--scenario {o.scenario}: {e}") from None


def _load_model(scenario, mc: bool = True):
    try:
        return load_skill_model(scenario.skill, mc=mc)
    except ModelLoadError as e:
        raise ScanError(f"--model: {e}") from None


def demo_w(path: str | Path, volunteer: int, align_s: float = DEMO_ALIGN_S) -> list[np.ndarray]:
    """The volunteer's demonstrations in ``path`` as ``w = (quat, wrench)`` [T_i, 10] each,
    frames before ``align_s`` dropped (empty list if the file holds none of theirs)."""

    out = []
    with DemoDataset(path) as ds:
        for key in ds.keys():
            if key[0] != volunteer:
                continue
            d = ds.load(key, images=False)
            keep = d.time - d.time[0] >= align_s
            out.append(np.concatenate([d.quat, d.wrench], axis=1)[keep])
    return out


# ------------------------------------------------------------------------------- the run


def build_scan_diagram(scenario, model, options: ScanOptions, meshcat=None,
                       video_path: Path | None = None, episode_recorder: bool = False,
                       extra=None):
    """(diagram, parts) with parts: station, systems, sinks, recorder, scenario and, with
    ``episode_recorder``, ``episode_recorder`` (the per-frame arrays the examination scores
    read: ``drake_us.systems.episode_recorder.EpisodeRecorder``; else None).

    ``extra(builder, station, systems)``, if given, adds more systems before the diagram is
    built (e.g. DAgger's shadow expert, ``drake_us.systems.dagger.AddShadowExpert``); what it
    returns is ``parts["extra"]``.

    The controller and the skill take their settings from ``scenario`` (its ``controller:`` and
    ``skill:`` sections), exactly as ``AddSkillScanController(..., scenario=...)`` does for any
    composing project."""
    builder = DiagramBuilder()
    station = builder.AddSystem(MakeScanStation(scenario, meshcat))
    station.set_name("station")
    systems = add_policy(builder, station, scenario, options.policy, model)
    sinks = add_scan_loggers(builder, station, systems, scenario.controller.period_s)
    period = systems.policy.period_s
    rec = builder.AddSystem(FrameRecorder(period, scenario.skill.encoder_offset_s, video_path))
    rec.set_name("frame_recorder")
    builder.Connect(station.GetOutputPort("ultrasound.image"), rec.GetInputPort("image"))
    builder.Connect(station.GetOutputPort("ultrasound.labels"), rec.GetInputPort("labels"))
    builder.Connect(systems.controller.GetOutputPort("phase"), rec.GetInputPort("phase"))
    builder.Connect(systems.policy.GetOutputPort("stable"), rec.GetInputPort("stable"))
    builder.Connect(station.GetOutputPort("ft.wrench_T"), rec.GetInputPort("wrench_T"))
    episode = None
    if episode_recorder:
        episode = builder.AddSystem(EpisodeRecorder(period, scenario.skill.encoder_offset_s))
        episode.set_name("episode_recorder")
        for src, dst in (("probe.pose_S", "probe_pose_S"), ("ultrasound.contact", "contact"),
                         ("ultrasound.labels", "labels")):
            builder.Connect(station.GetOutputPort(src), episode.GetInputPort(dst))
        builder.Connect(systems.controller.GetOutputPort("phase"), episode.GetInputPort("phase"))
    added = extra(builder, station, systems) if extra is not None else None
    diagram = builder.Build()
    diagram.set_name("closed_loop_scan")
    return diagram, {"station": station, "systems": systems, "sinks": sinks, "recorder": rec,
                     "scenario": scenario, "episode_recorder": episode, "extra": added}


#: The policies a scan can run: the learned skill, the synthetic sonographer (reads the
#: simulator's labels: an upper bound and a check of the scores), holding still and the
#: paper's Monte-Carlo baseline of the skill model (best of N = 50 candidates per image).
POLICIES = ("skill", "expert", "hold", "mc")
#: The policies that need the skill model.
MODEL_POLICIES = ("skill", "mc")
#: The hold-still baseline's normal force (N).
HOLD_FORCE_N = 10.0


@dataclass
class PolicySystems:
    """What ``add_policy`` added for a policy without an encoder (``expert``, ``hold``)."""

    policy: object
    controller: object
    fz_target: object
    encoder: object | None = None


def add_policy(builder, station, scenario, policy: str, model=None):
    """Adds ``policy`` (one of ``POLICIES``) and the scan controller onto ``station``, all with
    the scenario's settings. Returns the added systems (``.policy``, ``.controller``, and
    ``.encoder`` for the skill)."""
    if policy == "skill":
        return AddSkillScanController(builder, station, model, scenario=scenario)
    if policy == "mc":
        if model is None or model.mc is None:
            raise ScanError("--policy mc: the skill model has no MC baseline (mc.npz)")
        return AddMcScanController(builder, station, model, scenario=scenario,
                                   seed=scenario.random_seed)
    sup = scenario.controller.supervisor
    if policy == "expert":
        bmi = volunteer(scenario.volunteer).bmi
        habits = expert_habits(bmi, seed=scenario.random_seed,
                               scan_duration_s=float(sup.scan_duration or 60.0))
        s = AddExpertScanController(builder, station, habits,
                                    controller_config=scenario.controller,
                                    seed=scenario.random_seed)
        return PolicySystems(s.policy, s.controller, s.fz_target)
    if policy == "hold":
        plant = station.GetSubsystemByName("plant")
        arm = make_arm_plant()
        q0 = default_arm_positions(plant)
        q_start = start_orientation(arm, station_scan_frame(station), q0)
        q_start = np.array([1.0, 0, 0, 0]) if q_start is None else q_start
        hold = builder.AddSystem(ConstantPolicySystem(
            np.concatenate([q_start, [0.0, 0.0, HOLD_FORCE_N, 0.0, 0.0, 0.0]]),
            station_image_period(station, scenario.skill.image_period_s),
            scenario.skill.policy_offset_s))
        hold.set_name("hold_still")
        ctl, demux = AddScanController(builder, station, hold, controller=scenario.controller,
                                       arm_plant=arm, q_initial=q0)
        return PolicySystems(hold, ctl, demux)
    raise ScanError(f"--policy {policy!r}: one of {', '.join(POLICIES)}")


def _progress_line(t, t_max, phase, fz, rtf) -> str:
    return f"t={t:6.1f} s / {t_max:.0f} s  phase {phase:<8s} fz {fz:5.2f} N  RTF {rtf:4.2f}"


def simulate_scan(diagram, parts, scenario, options: ScanOptions, out=sys.stderr) -> dict:
    """Runs until the supervisor is DONE (or the time bound); returns timing figures."""


    sup = parts["scenario"].controller.supervisor
    ctl = parts["systems"].controller
    station = parts["station"]
    t_max = (sup.approach_timeout + sup.align_duration + float(sup.scan_duration)
             + sup.hold_duration + sup.retract_timeout + 1.0)
    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    seed_station_context(diagram, ctx, scenario.random_seed)
    sim.set_target_realtime_rate(float(options.realtime_rate))
    sim.Initialize()
    ready_unix_s = time.time()  # ready for the first step (benchmarks/bench_startup.py)
    ctl_ctx = ctl.GetMyContextFromRoot(ctx)
    st_ctx = station.GetMyContextFromRoot(ctx)
    tty = hasattr(out, "isatty") and out.isatty()
    wall0, cpu0 = time.perf_counter(), time.process_time()
    chunk, t, done_at, last_print = 0.5, 0.0, None, -1e9
    while t < t_max:
        t = min(t + chunk, t_max)
        sim.AdvanceTo(t)
        phase = ctl.phase(ctl_ctx)
        if options.progress:
            wall = time.perf_counter() - wall0
            if tty or wall - last_print >= 10.0 or phase == Phase.DONE:
                fz = float(station.GetOutputPort("ft.wrench_T").Eval(st_ctx)[2])
                line = _progress_line(t, t_max, phase.name, fz, t / max(wall, 1e-9))
                print(("\r" + line) if tty else line, end="" if tty else "\n", file=out,
                      flush=True)
                last_print = wall
        if phase == Phase.DONE:
            done_at = t
            break
    if options.progress and tty:
        print(file=out)
    wall = time.perf_counter() - wall0
    cpu = time.process_time() - cpu0
    return {"sim_time_s": float(sim.get_context().get_time()), "wall_time_s": wall,
            "cpu_time_s": cpu, "finished": done_at is not None, "t_max_s": t_max,
            "ready_unix_s": ready_unix_s, "context": ctx, "simulator": sim}


def run_scan(options: ScanOptions, out=sys.stderr) -> ScanResult:
    """Validates, builds, simulates, writes the outputs and returns the metrics."""
    _check_options(options)
    scenario = _load_scenario(options)
    model = _load_model(scenario, mc=options.policy == "mc") \
        if options.policy in MODEL_POLICIES else None
    out_dir = Path(options.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    notes: list[str] = []
    files: dict[str, Path] = {}
    step = float(scenario.plant_config.time_step)
    mpc_cfg = scenario.controller.mpc
    if step > MAX_CLEAN_TIME_STEP_S + 1e-12 and mpc_cfg.max_normal_acceleration is None \
            and not mpc_cfg.probe_inertia_compensation:
        msg = (f"plant time step {step * 1e3:.0f} ms: above {MAX_CLEAN_TIME_STEP_S * 1e3:.0f} ms "
               f"the MPC force loop chatters on this station without the probe's inertia "
               f"compensation (docs/scan.md, known issues); --set "
               f"controller.mpc.probe_inertia_compensation=true or --set "
               f"plant_config.time_step={MAX_CLEAN_TIME_STEP_S} avoids it")
        notes.append(msg)
        print(f"note: {msg}", file=out, flush=True)

    meshcat = None
    if not options.meshcat:
        scenario.meshcat.enabled = False  # else the station makes its own
    if options.meshcat and scenario.meshcat.enabled:

        meshcat = make_meshcat(scenario.meshcat)
        # Recorded live or headless; the file can be watched offline after the run.
        scenario.meshcat.html_path = str(out_dir / "meshcat.html")
        if not options.headless:
            print(f"Meshcat: {meshcat.web_url()}", file=out, flush=True)
    video_path = out_dir / "frames.mp4" if options.video else None
    diagram, parts = build_scan_diagram(scenario, model, options, meshcat, video_path,
                                        episode_recorder=True)
    rec = parts["recorder"]
    if rec.video_error:
        notes.append(rec.video_error)
        print(f"note: {rec.video_error}", file=out)

    timing = simulate_scan(diagram, parts, scenario, options, out)
    rec.close()
    if rec.video_error and rec.video_error not in notes:  # a frame the writer could not encode
        notes.append(rec.video_error)
        print(f"note: {rec.video_error}", file=out)
    if video_path is not None and rec.video_error is None:
        files["video"] = video_path
    if meshcat is not None:
        files["meshcat"] = save_recording(meshcat, scenario.meshcat.html_path)

    control = logs_to_arrays(parts["sinks"], timing["context"])
    control["quat"] = np.asarray(control["pose"])[:, :4]
    control["policy_fz"] = np.asarray(control["policy_wrench"])[:, 2]
    frames = rec.arrays()
    sup = scenario.controller.supervisor
    m = scan_metrics(control, frames, contact_force_N=sup.contact_lost_force,
                     fz_clip=(sup.contact_force, sup.force_limit - sup.force_margin))
    m["volunteer"] = int(options.volunteer)
    m["policy"] = options.policy
    m["placement"] = dc_asdict(scenario.placement)
    m["scan_duration_s"] = float(options.duration_s)
    m["sim_time_s"] = timing["sim_time_s"]
    m["wall_time_s"] = timing["wall_time_s"]
    m["cpu_time_s"] = timing["cpu_time_s"]
    m["ready_unix_s"] = timing["ready_unix_s"]
    m["realtime_factor"] = timing["sim_time_s"] / max(timing["wall_time_s"], 1e-9)
    m["realtime_factor_cpu"] = timing["sim_time_s"] / max(timing["cpu_time_s"], 1e-9)
    m["finished"] = bool(timing["finished"])
    m["force_limit_N"] = float(sup.force_limit)
    m["max_force_below_limit"] = bool(m["max_force_N"] < sup.force_limit)
    enc = parts["systems"].encoder
    enc_t = np.asarray(enc.step_times_s if enc is not None else [])
    pol_t = np.asarray(getattr(parts["systems"].policy, "step_times_s", []))
    n = min(len(enc_t), len(pol_t))
    m["policy_fps"] = float(1.0 / np.median(enc_t[:n] + pol_t[:n])) if n else float("nan")
    m["encoder_ms_median"] = float(1e3 * np.median(enc_t)) if len(enc_t) else float("nan")
    m["policy_ms_median"] = float(1e3 * np.median(pol_t)) if len(pol_t) else float("nan")
    diag = np.asarray(control["diagnostics"])
    active = diag[:, DIAGNOSTICS.index("iterations")] > 0
    solve = diag[active, DIAGNOSTICS.index("solve_time_s")]
    m["mpc_solve_ms_p50"] = float(1e3 * np.median(solve)) if solve.size else float("nan")
    m["mpc_solve_ms_p99"] = float(1e3 * np.percentile(solve, 99)) if solve.size else float("nan")
    m["mpc_failures"] = int(np.sum(diag[:, DIAGNOSTICS.index("status")] > 0))
    events = [{"t": e.t, "from": e.from_phase.name, "to": e.to_phase.name,
               "fault": e.fault.name, "message": e.message}
              for e in parts["systems"].controller.events]
    m["faults"] = sorted({e["fault"] for e in events if e["fault"] != "NONE"})

    demos_path = Path(options.demos_data) if options.demos_data else (
        DEFAULT_DEMOS if DEFAULT_DEMOS.is_file() else None)
    m["distribution_distance"] = _distance_to_demos(demos_path, options.volunteer, control,
                                                    parts, scenario, notes)
    m["views"] = view_scores(parts["episode_recorder"], options.volunteer, notes)
    m["notes"] = notes

    # The run is finished: every output is written even if one of them fails, and the first
    # failure is raised only after the others are on disk.
    failures: list[BaseException] = []

    def attempt(name: str, write):
        try:
            files[name] = write()
        except Exception as e:  # noqa: BLE001 - keep writing the other outputs
            failures.append(e)
            notes.append(f"{name} not written: {type(e).__name__}: {' '.join(str(e).split())}")

    attempt("events", lambda: _write_text(out_dir / "events.json",
                                          json.dumps(events, indent=2) + "\n"))
    attempt("timeseries", lambda: write_timeseries(
        out_dir / "timeseries.h5", control, frames,
        {"volunteer": int(options.volunteer),
         "model": str(resolve_model_dir(scenario.skill.model)),
         "scenario": _dump(scenario), "metrics": m}, DIAGNOSTICS))

    def plots():
        files["force_plot"], po = plot_tracking(out_dir, control, sup.force_limit)
        return po

    attempt("orientation_plot", plots)
    attempt("metrics", lambda: write_metrics(out_dir / "metrics.json", m))
    if failures:
        raise failures[0]
    return ScanResult(metrics=m, out_dir=out_dir, files=files, events=events, notes=notes)


def _write_text(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def _distance_to_demos(demos_path: Path | None, volunteer: int, control: dict, parts: dict,
                       scenario, notes: list[str]) -> dict | None:
    """The (q, f) distribution distance of the scan phase to the volunteer's demonstrations, or
    None with a note saying why not. Never raises: a finished run's outputs come first."""

    if demos_path is None:
        notes.append("distribution distance skipped: no demonstrations (data/benchmark.h5 "
                     "absent; pass --demos-data FILE)")
        return None
    try:
        demos = demo_w(demos_path, volunteer)
        scan = np.asarray(control["phase"]).round() == 2
        step = max(1, int(round(parts["systems"].policy.period_s
                                / scenario.controller.period_s)))
        w_loop = np.concatenate([control["quat"], control["wrench"]], axis=1)[scan][::step]
        if not demos:
            notes.append(f"distribution distance skipped: {demos_path} has no demonstrations "
                         f"of volunteer {volunteer}")
            return None
        if len(w_loop) < 2:
            notes.append("distribution distance skipped: the scan phase has < 2 frames")
            return None
        dd = distribution_distance(w_loop, demos)
    except Exception as e:  # noqa: BLE001 - an optional metric must not lose the run
        notes.append(f"distribution distance failed: {type(e).__name__}: "
                     f"{' '.join(str(e).split())}")
        return None
    dd["demos_file"] = str(demos_path)
    return dd


def view_scores(episode_recorder, volunteer: int, notes: list[str]) -> dict | None:
    """The examination's ground-truth scores of this run (``drake_us.views``: long-axis and
    short-axis view acquired, time to acquire, longest hold, sweep coverage), or None with a
    note. Never raises: a finished run's outputs come first."""
    try:
        run = EpisodeRun(**episode_recorder.arrays())
        scores = EpisodeScorer(make_patient(volunteer)).score(run).as_dict()
    except Exception as e:  # noqa: BLE001 - an optional metric must not lose the run
        notes.append(f"view scores failed: {type(e).__name__}: {' '.join(str(e).split())}")
        return None
    return {k: (bool(v) if isinstance(v, (bool, np.bool_)) else v) for k, v in scores.items()}


def _dump(scenario) -> str:
    return dump_scenario(scenario)


def _views_line(v: dict | None) -> str:
    if not v:
        return "n/a"

    def view(name: str) -> str:
        if v[f"{name}_acquired"]:
            return (f"acquired at {v[f'{name}_time_s']:.1f} s "
                    f"(held {v[f'{name}_longest_hold_s']:.1f} s)")
        return f"not acquired (longest hold {v[f'{name}_longest_hold_s']:.1f} s)"

    return (f"long axis {view('long_axis')}; short axis {view('short_axis')}; "
            f"coverage {v['coverage']:.0%}")


def summary(result: ScanResult) -> str:
    """A few lines for the end of the run."""
    m = result.metrics

    def f(key, fmt="{:.3f}"):
        v = m.get(key)
        return "n/a" if v is None or (isinstance(v, float) and not math.isfinite(v)) \
            else fmt.format(v)

    dd = m.get("distribution_distance")
    dd_s = "n/a" if not dd else (f"{dd['energy_distance']:.3f} (between demos "
                                 f"{dd['reference_between_demos']:.3f})")
    lines = [
        f"volunteer {m['volunteer']}: scan {m['scan_duration_s']:.0f} s, "
        f"{'finished' if m['finished'] else 'NOT finished'}, faults: "
        f"{', '.join(m['faults']) or 'none'}",
        f"  force RMSE {f('force_rmse_N')} N   orientation RMSE {f('orientation_rmse_deg')} deg"
        f"   max force {f('max_force_N', '{:.2f}')} N (limit {m['force_limit_N']:.0f} N)",
        f"  in contact {f('contact_fraction', '{:.1%}')}   kidney visible "
        f"{f('kidney_visible_fraction', '{:.1%}')}   adapted {f('adapted_fraction', '{:.1%}')}",
        f"  realtime factor {f('realtime_factor', '{:.2f}')} "
        f"(CPU {f('realtime_factor_cpu', '{:.2f}')})"
        f"   policy {f('policy_fps', '{:.0f}')} FPS   MPC solve p99 "
        f"{f('mpc_solve_ms_p99', '{:.2f}')} ms",
        f"  (q, f) distance to the demonstrations: {dd_s}",
        f"  examination: {_views_line(m.get('views'))}",
        f"  outputs: {result.out_dir}",
    ]
    lines += [f"  note: {n}" for n in result.notes]
    return "\n".join(lines)


# ------------------------------------------------------------------------------- command line


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The scan options (``sims/run_scan.py`` and ``drake-us scan``)."""
    parser.add_argument("--volunteer", type=int, default=13, help="volunteer id 1..24 (13)")
    parser.add_argument("--duration", type=float, default=60.0,
                        help="scan-phase length in seconds (60)")
    parser.add_argument("--scenario", default="sim",
                        help="scenario YAML file, or a shipped one: sim, ci, hardware (sim)")
    parser.add_argument("--scenario_text", default="{}",
                        help="YAML snippet merged over the scenario")
    parser.add_argument("--set", dest="overrides", action="append", default=[],
                        metavar="KEY=VALUE", help="override a scenario field (repeatable)")
    parser.add_argument("--model", default=None,
                        help="skill model directory, or a shipped model: examination (the "
                             "best examination skill; sim.yaml's) or default (the paper's "
                             "image-only GMM) (default: the scenario's skill.model)")
    parser.add_argument("--headless", action="store_true",
                        help="no live viewer; record Meshcat to OUT/meshcat.html")
    parser.add_argument("--no-meshcat", action="store_true", help="no Meshcat at all")
    parser.add_argument("--no-video", action="store_true", help="do not write frames.mp4")
    parser.add_argument("--out", default=None, help="output directory (runs/scan_vNN)")
    parser.add_argument("--align", type=float, default=4.0,
                        help="seconds held vertical after contact (4)")
    parser.add_argument("--demos-data", default=None,
                        help="demonstrations for the distribution distance "
                             "(default data/benchmark.h5 if present)")
    parser.add_argument("--realtime-rate", type=float, default=0.0,
                        help="simulator target realtime rate (0: as fast as possible)")
    parser.add_argument("--quiet", action="store_true", help="no progress display")
    parser.add_argument("--policy", default="skill", choices=POLICIES,
                        help="what drives the controller: the learned skill (default), the "
                             "synthetic sonographer (expert, reads the simulator's labels), "
                             "hold (hold the start pose at 10 N) or mc (the model's Monte-Carlo "
                             "baseline, N = 50)")
    parser.add_argument("--placement", default=None, metavar="SPEC",
                        help="start placement: 'case=I[,seed=S]' (case I of the examination "
                             "benchmark's seeded placements; 0 = nominal) or explicit "
                             "'yaw=DEG,tilt=DEG,rock=DEG,x=MM,s=MM' (any subset)")


def placement_overrides(spec: str | None) -> list[str]:
    """Scenario overrides for a ``--placement`` spec (see ``add_arguments``); ScanError on a bad
    one. Seeded cases are those of ``drake_us.examination`` (same seed, same case)."""
    if not spec:
        return []
    items = {}
    for part in spec.split(","):
        key, sep, value = part.partition("=")
        try:
            if not sep:
                raise ValueError
            items[key.strip()] = float(value)
        except ValueError:
            raise ScanError(f"--placement {spec!r}: expected key=number items, got {part!r}"
                            ) from None
    if not all(math.isfinite(v) for v in items.values()):
        raise ScanError(f"--placement {spec!r}: values must be finite")
    if "case" in items:
        extra = set(items) - {"case", "seed"}
        case, seed = items["case"], items.get("seed", 0.0)
        if extra or case != int(case) or case < 0 or seed != int(seed) or seed < 0:
            raise ScanError(f"--placement {spec!r}: 'case=I[,seed=S]' with integers >= 0")
        values = sample_placement_values(int(seed), int(case))
    else:
        unknown = set(items) - {"yaw", "tilt", "rock", "x", "s"}
        if unknown:
            raise ScanError(f"--placement {spec!r}: unknown {', '.join(sorted(unknown))} (yaw, "
                            "tilt, rock in degrees; x, s in mm)")
        values = (math.radians(items.get("yaw", 0.0)), math.radians(items.get("tilt", 0.0)),
                  math.radians(items.get("rock", 0.0)), 1e-3 * items.get("x", 0.0),
                  1e-3 * items.get("s", 0.0))
    keys = ("yaw_rad", "tilt_rad", "rock_rad", "offset_x_m", "offset_s_m")
    return [f"placement.{k}={v!r}" for k, v in zip(keys, values)]


def options_from_args(args: argparse.Namespace) -> ScanOptions:
    out = args.out or f"runs/scan_v{args.volunteer:02d}"
    return ScanOptions(
        volunteer=args.volunteer, duration_s=args.duration, scenario=args.scenario,
        scenario_text=args.scenario_text, overrides=list(args.overrides),
        model_dir=args.model, out_dir=out, headless=args.headless,
        meshcat=not args.no_meshcat, align_s=args.align, demos_data=args.demos_data,
        policy=args.policy, placement=placement_overrides(args.placement),
        video=not args.no_video, realtime_rate=args.realtime_rate, progress=not args.quiet,
    )


def run_args(args: argparse.Namespace) -> int:
    os.environ.setdefault("DRAKE_ALLOW_NETWORK", "lcm:meshcat")
    result = run_scan(options_from_args(args))
    print(summary(result))
    return 0


def main(argv: list[str] | None = None, prog: str = "run_scan.py") -> int:
    """Command line; bad arguments and inputs print one line and return 2
    (``drake_us.checks.user_error_message``, as ``drake-us``)."""
    parser = argparse.ArgumentParser(prog=prog, description="Closed-loop robotic ultrasound "
                                     "scan of one simulated volunteer with a learned skill.")
    add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return run_args(args)
    except Exception as e:

        msg = user_error_message(e)  # the project's, OS and decode errors: one line
        if msg is None:
            raise
        print(f"{prog}: error: {msg}", file=sys.stderr)
        return 2
