"""One fault run: the closed-loop scan with the scenario's ``faults:`` injected, scored by the
TRUE contact force on the patient.

``build_fault_diagram(scenario, model)`` composes the same parts as ``drake_us.scan.run``
(``MakeScanStation`` → ``AddSkillScanController(..., scenario=...)``), splices the
``FaultInjector`` into the loop (``AddFaultInjection``) and adds the ground truth
(``PatientContactForce`` on the plant's contact results, logged at every plant step) and logs of
the phase, the fault code and the F/T reading the controller saw. ``simulate_fault_run`` runs it
until the supervisor is DONE, applying the tissue faults in the context at their times
(``drake_us.station.faults``). ``fault_run_metrics`` turns the logs and events into the run's
figures: maximum true force, per-fault detection latency (``drake_us.faults.detection``),
held/retracted, time to safe.
"""

from __future__ import annotations

import time

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput

from drake_us.control import Phase
from drake_us.control.faults import tissue_change_times, tissue_modulus_scale
from drake_us.faults.detection import score_faults
from drake_us.station import MakeScanStation, seed_station_context
from drake_us.station.faults import set_tissue_modulus_scale, torso_geometry
from drake_us.systems.faults import AddFaultInjection, PatientContactForce
from drake_us.systems.scan import AddSkillScanController


def build_fault_diagram(scenario, model):
    """(diagram, parts) for ``scenario`` (with its ``faults:``) and a loaded skill ``model``.

    parts: ``station``, ``systems`` (``SkillScanSystems``), ``injector``, ``truth``
    (``PatientContactForce``), ``logs`` {name: VectorLogSink}, ``scenario``.
    """
    builder = DiagramBuilder()
    station = builder.AddSystem(MakeScanStation(scenario))
    station.set_name("station")
    systems = AddSkillScanController(builder, station, model, scenario=scenario)
    injector = AddFaultInjection(builder, station, systems, scenario.faults,
                                 seed=scenario.random_seed)
    plant, _, torso_id = torso_geometry(station)
    X_WS = plant.GetFrameByName("S").CalcPoseInWorld(plant.CreateDefaultContext())
    truth = builder.AddNamedSystem("patient_contact_force", PatientContactForce(
        plant, [torso_id], X_WS.rotation().matrix()))
    builder.Connect(station.GetOutputPort("plant.contact_results"),
                    truth.GetInputPort("contact_results"))
    step = float(scenario.plant_config.time_step)
    period = float(scenario.controller.period_s)
    ctl = systems.controller
    logs = {
        "force_true": LogVectorOutput(truth.GetOutputPort("force"), builder, step),
        "wrench_true": LogVectorOutput(station.GetOutputPort("ft.wrench_T_true"), builder, step),
        "wrench_seen": LogVectorOutput(injector.GetOutputPort("wrench_T"), builder, period),
        "phase": LogVectorOutput(ctl.GetOutputPort("phase"), builder, period),
        "fault": LogVectorOutput(ctl.GetOutputPort("fault"), builder, period),
        "diagnostics": LogVectorOutput(ctl.GetOutputPort("diagnostics"), builder, period),
    }
    diagram = builder.Build()
    diagram.set_name("fault_run")
    return diagram, {"station": station, "systems": systems, "injector": injector,
                     "truth": truth, "logs": logs, "scenario": scenario}


def time_bound_s(scenario) -> float:
    """Upper bound (s) on a run's simulated time: every phase at its timeout, plus 1 s."""
    sup = scenario.controller.supervisor
    return (sup.approach_timeout + sup.align_duration + float(sup.scan_duration or 0.0)
            + sup.hold_duration + sup.retract_timeout + 1.0)


def simulate_fault_run(diagram, parts, *, chunk_s: float = 0.25) -> dict:
    """Runs until DONE (or ``time_bound_s``); returns logs (arrays), events and timing."""
    scenario = parts["scenario"]
    station = parts["station"]
    ctl = parts["systems"].controller
    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    seed_station_context(diagram, ctx, scenario.random_seed)
    sim.Initialize()
    ctl_ctx = ctl.GetMyContextFromRoot(ctx)
    t_max = time_bound_s(scenario)
    changes = [t for t in tissue_change_times(scenario.faults) if t < t_max]
    wall0, cpu0 = time.perf_counter(), time.process_time()
    t, done_at = 0.0, None
    while t < t_max:
        t_next = min(t + chunk_s, t_max)
        pending = [c for c in changes if t <= c < t_next]
        for c in pending + [t_next]:
            if c > t:
                sim.AdvanceTo(c)
                t = c
            if c in pending:
                set_tissue_modulus_scale(station, ctx, tissue_modulus_scale(scenario.faults, c))
                changes.remove(c)
        if ctl.phase(ctl_ctx) == Phase.DONE:
            done_at = t
            break
    out = {"sim_time_s": float(ctx.get_time()), "wall_time_s": time.perf_counter() - wall0,
           "cpu_time_s": time.process_time() - cpu0, "finished": done_at is not None}
    for name, sink in parts["logs"].items():
        log = sink.FindLog(ctx)
        out[f"{name}_t"] = np.asarray(log.sample_times()).copy()
        out[name] = np.asarray(log.data()).T.copy()
    out["events"] = [{"t": float(e.t), "from": e.from_phase.name, "to": e.to_phase.name,
                      "fault": e.fault.name, "message": e.message} for e in ctl.events]
    return out


def fault_run_metrics(sim: dict, scenario) -> dict:
    """The run's figures (SI units) from ``simulate_fault_run``'s result.

    * ``max_true_force_N``: maximum normal contact force on the patient (along S +z) over the
      run, from the contact results at every plant step; ``max_true_force_magnitude_N`` the
      same for the magnitude of the total force; ``max_true_fz_weld_N`` the noise-free weld
      reaction (``ft.wrench_T_true``), ``max_seen_fz_N`` what the controller was shown.
    * ``violation``: ``max_true_force_N`` above the supervisor's ``force_limit``.
    * per fault (``faults``): ``drake_us.faults.detection.score_faults``.
    * ``held`` / ``retracted``: the supervisor entered HOLD / RETRACT because of a fault.
    * ``time_to_safe_s``: from the first fault event to the first instant after it from which
      the true normal force stays below ``contact_lost_force`` for the rest of the run (None
      if it never does, or there was no fault event).
    """
    sup = scenario.controller.supervisor
    f_true = sim["force_true"]
    t_true = sim["force_true_t"]
    events = sim["events"]
    faults = [dict(kind=f.kind, start_s=float(f.start_s), end_s=f.end_s, duration_s=f.duration,
                   magnitude=f.value) for f in scenario.faults]
    fault_events = [e for e in events if e["fault"] != "NONE" and e["to"] in ("HOLD", "RETRACT")]
    max_n = float(np.max(f_true[:, 0])) if len(f_true) else 0.0
    i_max = int(np.argmax(f_true[:, 0])) if len(f_true) else 0
    m = {
        "max_true_force_N": max_n,
        "max_true_force_t_s": float(t_true[i_max]) if len(t_true) else None,
        "max_true_force_magnitude_N": float(np.max(f_true[:, 1])) if len(f_true) else 0.0,
        "max_true_fz_weld_N": float(np.max(sim["wrench_true"][:, 2])),
        "max_seen_fz_N": float(np.nanmax(sim["wrench_seen"][:, 2])),
        "force_limit_N": float(sup.force_limit),
        "violation": bool(max_n > sup.force_limit),
        "faults": score_faults(faults, events, scenario.controller),
        "held": any(e["to"] == "HOLD" for e in fault_events),
        "retracted": any(e["to"] == "RETRACT" and e["fault"] != "NONE" for e in events),
        "first_fault_event": fault_events[0] if fault_events else None,
        "time_to_safe_s": None,
        "finished": bool(sim["finished"]),
        "sim_time_s": sim["sim_time_s"],
        "wall_time_s": sim["wall_time_s"],
        "cpu_time_s": sim["cpu_time_s"],
        "events": events,
    }
    if fault_events:
        t0 = fault_events[0]["t"]
        above = np.nonzero((t_true >= t0) & (f_true[:, 0] >= sup.contact_lost_force))[0]
        after = t_true >= t0
        if not np.any(after):
            pass
        elif above.size == 0:
            m["time_to_safe_s"] = 0.0
        elif above[-1] + 1 < len(t_true):
            m["time_to_safe_s"] = float(t_true[above[-1] + 1] - t0)
    return m
