"""Cost of the examination benchmark's bookkeeping: placement reachability and episode scores.

* Reachability: ``Reachability(v).placements(n, seed)`` for the volunteers (IK at the skin and
  at the pressed depth per candidate); reports the time per placement and the redraws.
* Scores: ``EpisodeScorer`` construction (kidney voxels, long-axis reference simulator) and
  ``score`` of one synthetic 60 s episode at 10 Hz (600 frames: a fan sweep with a short-axis
  quarter turn, labels rendered by the ultrasound simulator, forces 4-12 N so several reference
  bins are rendered), wall and CPU time.
* Expert episodes: the expert driving the station (``systems/sim.yaml``) in closed loop from
  the nominal placement, recorded (``EpisodeRecorder``) and scored; sim, wall and CPU time.

    .venv/bin/python benchmarks/bench_examination.py [--volunteers 1-24] [--placements 11]
        [--expert-volunteers 13] [--expert-scan-s 40] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import numpy as np


def _volunteers(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        a, _, b = part.partition("-")
        out += list(range(int(a), int(b or a) + 1))
    return out


def bench_reach(volunteers: list[int], n: int, seed: int) -> dict:
    from drake_us.examination.placements import Reachability

    wall0, cpu0 = time.perf_counter(), time.process_time()
    redraws, candidates = 0, 0
    for v in volunteers:
        s = Reachability(v).placements(n, seed)
        redraws += s.redraws
        candidates += len(s.placements) + s.redraws
    wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    return {"episodes": len(volunteers) * n, "candidates": candidates, "redraws": redraws,
            "wall_ms_per_candidate": 1e3 * wall / candidates,
            "cpu_ms_per_candidate": 1e3 * cpu / candidates}


def sweep_episode(patient, n: int = 600, rate_hz: float = 10.0):
    """A 60 s path: long-axis fan sweep, a quarter turn, a short-axis fan sweep; rendered."""
    from drake_us.geometry import quat_from_axis_angle, quat_multiply
    from drake_us.ultrasound import UltrasoundSimulator
    from drake_us.views import EpisodeRun

    t = np.arange(n) / rate_hz
    q0, p0 = patient.kidney_long_axis_pose()
    yaw = np.clip((t - 30.0) / 5.0, 0.0, 1.0) * np.pi / 2
    fan = np.radians(14.0) * np.sin(2 * np.pi * t / 8.0)
    q = np.array([quat_multiply(quat_multiply(q0, quat_from_axis_angle([0, 0, 1.0], a)),
                                quat_from_axis_angle([1.0, 0, 0], b)) for a, b in zip(yaw, fan)])
    force = 8.0 + 4.0 * np.sin(2 * np.pi * t / 13.0)
    p = np.tile(p0, (n, 1))
    _, labels = UltrasoundSimulator(patient).render_batch(q, p, force)
    depth = np.asarray(patient.indentation_m(force))
    pose = np.concatenate([q, p + depth[:, None] * np.array([0.0, 0, 1])], axis=1)
    return EpisodeRun(t, pose, force, labels, np.full(n, 2))


def bench_scores(volunteer: int) -> dict:
    from drake_us.anatomy import make_patient
    from drake_us.views import EpisodeScorer

    patient = make_patient(volunteer)
    run = sweep_episode(patient)
    wall0, cpu0 = time.perf_counter(), time.process_time()
    scorer = EpisodeScorer(patient)
    wall1, cpu1 = time.perf_counter(), time.process_time()
    s = scorer.score(run)
    wall2, cpu2 = time.perf_counter(), time.process_time()
    s2 = scorer.score(run)  # reference bins cached now
    wall3, cpu3 = time.perf_counter(), time.process_time()
    assert json.dumps(s2.as_dict()) == json.dumps(s.as_dict())  # NaN-safe
    return {"frames": len(run), "voxels": int(scorer.voxels_S.shape[0]),
            "scorer_build_wall_s": wall1 - wall0, "scorer_build_cpu_s": cpu1 - cpu0,
            "score_first_wall_s": wall2 - wall1, "score_first_cpu_s": cpu2 - cpu1,
            "score_cached_wall_s": wall3 - wall2, "score_cached_cpu_s": cpu3 - cpu2,
            "scores": s.as_dict()}


def expert_episode(volunteer: int, scan_s: float, scenario: str = "sim", seed: int = 0,
                   short_axis: bool | None = None) -> dict:
    """The expert driving the station in closed loop from the nominal placement: approach, 4 s
    alignment, ``scan_s`` of examination, retract; recorded and scored."""
    from dataclasses import replace

    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder

    from drake_us.anatomy import make_patient
    from drake_us.cohort import volunteer as cohort_volunteer
    from drake_us.control import Phase, SupervisorConfig
    from drake_us.station import MakeScanStation, load_scenario, seed_station_context
    from drake_us.systems.controller import ScanControllerConfig
    from drake_us.systems.episode_recorder import EpisodeRecorder
    from drake_us.systems.expert import AddExpertScanController, expert_habits
    from drake_us.views import EpisodeRun, EpisodeScorer

    sc = load_scenario(scenario, overrides=[f"volunteer={volunteer}", "meshcat.enabled=false"])
    builder = DiagramBuilder()
    station = builder.AddSystem(MakeScanStation(sc))
    h = expert_habits(cohort_volunteer(volunteer).bmi, seed=seed, scan_duration_s=scan_s)
    if short_axis is not None:
        h = replace(h, short_axis=bool(short_axis))
    cfg = replace(ScanControllerConfig(),
                  supervisor=SupervisorConfig(align_duration=4.0, scan_duration=scan_s))
    parts = AddExpertScanController(builder, station, h, controller_config=cfg, seed=seed)
    rec = builder.AddSystem(EpisodeRecorder(parts.expert.period_s, 0.002))
    for src, dst in (("probe.pose_S", "probe_pose_S"), ("ultrasound.contact", "contact"),
                     ("ultrasound.labels", "labels")):
        builder.Connect(station.GetOutputPort(src), rec.GetInputPort(dst))
    builder.Connect(parts.controller.GetOutputPort("phase"), rec.GetInputPort("phase"))
    diagram = builder.Build()
    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    seed_station_context(diagram, ctx, sc.random_seed)
    ctl_ctx = parts.controller.GetMyContextFromRoot(ctx)
    wall0, cpu0 = time.perf_counter(), time.process_time()
    t = 0.0
    while t < scan_s + 30.0 and parts.controller.phase(ctl_ctx) != Phase.DONE:
        t += 1.0
        sim.AdvanceTo(t)
    wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    run = EpisodeRun(**rec.arrays())
    scores = EpisodeScorer(make_patient(volunteer)).score(run)
    phases = [int(p) for p in np.unique(np.asarray(rec.arrays()["phase"]))]
    steps = np.asarray(parts.expert.step_times_s)
    return {"volunteer": volunteer, "scenario": scenario, "scan_s": scan_s,
            "short_axis_habit": h.short_axis,
            "sim_s": ctx.get_time(), "wall_s": wall, "cpu_s": cpu,
            "rtf_cpu": ctx.get_time() / cpu, "expert_step_ms_p50": 1e3 * float(np.median(steps)),
            "controller_phases": phases, "faults": [int(e.fault) for e in parts.controller.events
                                                     if int(e.fault)],
            "expert_phases_reached": sorted({int(v) for v in parts.expert.phase_log}),
            "scores": scores.as_dict()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--volunteers", default="1-24")
    ap.add_argument("--placements", type=int, default=11)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--score-volunteer", type=int, default=13)
    ap.add_argument("--expert-volunteers", default="13",
                    help="closed-loop expert episodes (nominal placement); '' for none")
    ap.add_argument("--expert-scan-s", type=float, default=40.0)
    ap.add_argument("--expert-short-axis", action="store_true",
                    help="make the expert's short-axis excursion (a habit drawn per seed)")
    ap.add_argument("--json")
    a = ap.parse_args()
    out = {"machine": f"{platform.node()} {platform.processor() or platform.machine()}, "
                      f"{os.cpu_count()} CPUs", "load_1min": os.getloadavg()[0],
           "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
           "reach": bench_reach(_volunteers(a.volunteers), a.placements, a.seed),
           "scores": bench_scores(a.score_volunteer),
           "expert": [expert_episode(v, a.expert_scan_s,
                                     short_axis=True if a.expert_short_axis else None) for v in
                      (_volunteers(a.expert_volunteers) if a.expert_volunteers else [])]}
    print(json.dumps(out, indent=1, default=float))
    if a.json:
        with open(a.json, "w") as f:
            json.dump(out, f, indent=1, default=float)


if __name__ == "__main__":
    main()
