"""Realtime factor of the scan station: probe pressing a constant force, ultrasound at 10 Hz.

    .venv/bin/python benchmarks/bench_station.py                 # sim.yaml, volunteer 13, 10 N
    .venv/bin/python benchmarks/bench_station.py --grid          # time step x mesh resolution
    .venv/bin/python benchmarks/bench_station.py --renderer none # physics only (image = force)

Reported per configuration: realtime factor by wall clock and by process CPU time (best of
``--repeat`` windows after a settling phase; CPU time is the fairer figure on a shared machine),
the mean F/T fz over the window, the plant's and the image law's indentation, and the renderer's
own cost per frame. Headless: Meshcat off unless ``--meshcat`` (then recording to HTML is on too).
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

os.environ.setdefault("DRAKE_ALLOW_NETWORK", "lcm:meshcat")


class _ForceImage:
    """Physics-only stand-in for the B-mode renderer: a uniform image whose grey is the force."""

    def render(self, q_SP, p_SP, force_N):
        img = np.full((224, 224), min(int(force_N * 10), 255), np.uint8)
        return img, np.zeros((224, 224), np.uint8)


def measure(scenario, force_N: float, settle_s: float, window_s: float, repeat: int,
            renderer_kind: str, meshcat: bool) -> dict:
    from pydrake.systems.analysis import Simulator

    from drake_us.anatomy import make_patient
    from drake_us.station import seed_station_context
    from drake_us.station.press import build_press_diagram

    patient = make_patient(scenario.volunteer)
    renderer = _ForceImage() if renderer_kind == "none" else None
    mc = None
    if meshcat:
        from drake_us.station.visualization import make_meshcat

        scenario.meshcat.html_path = "/tmp/bench_station.html"
        mc = make_meshcat(scenario.meshcat)
    t0 = time.perf_counter()
    diagram, station, _ = build_press_diagram(scenario, force_N, patient=patient,
                                              renderer=renderer, meshcat=mc)
    build_s = time.perf_counter() - t0
    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    seed_station_context(diagram, ctx, scenario.random_seed)
    sim.AdvanceTo(settle_s)
    walls, cpus, fz = [], [], []
    sc = station.GetMyContextFromRoot(ctx)
    t = settle_s
    for _ in range(repeat):
        w0, c0 = time.perf_counter(), time.process_time()
        t += window_s
        sim.AdvanceTo(t)
        walls.append(time.perf_counter() - w0)
        cpus.append(time.process_time() - c0)
        fz.append(station.GetOutputPort("ft.wrench_T").Eval(sc)[2])
    contact = station.GetOutputPort("ultrasound.contact").Eval(sc)
    return dict(build_s=build_s, rtf_wall=window_s / min(walls), rtf_cpu=window_s / min(cpus),
                fz=float(np.mean(fz)), depth_plant_mm=1e3 * contact[1],
                depth_image_mm=1e3 * contact[2])


def render_cost_ms(volunteer: int, n: int = 20) -> tuple[float, float]:
    from drake_us.anatomy import make_patient
    from drake_us.ultrasound import ProbeSpec, UltrasoundSimulator

    sim = UltrasoundSimulator(make_patient(volunteer), ProbeSpec())
    q = np.array([1.0, 0, 0, 0])
    sim.render(q, np.zeros(3), 10.0)
    w0, c0 = time.perf_counter(), time.process_time()
    for i in range(n):
        sim.render(q, np.array([0.0005 * i, 0, 0]), 10.0)
    return 1e3 * (time.perf_counter() - w0) / n, 1e3 * (time.process_time() - c0) / n


def main() -> None:
    from drake_us.station import load_scenario

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="sim")
    ap.add_argument("--volunteer", type=int, default=13)
    ap.add_argument("--force", type=float, default=10.0)
    ap.add_argument("--settle", type=float, default=2.0, help="s simulated before timing")
    ap.add_argument("--window", type=float, default=2.0, help="s simulated per timed window")
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--renderer", choices=("real", "none"), default="real")
    ap.add_argument("--meshcat", action="store_true")
    ap.add_argument("--grid", action="store_true", help="sweep time step and mesh resolution")
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    args = ap.parse_args()

    configs = [[]]
    if args.grid:
        configs = [[f"plant_config.time_step={dt}", f"patient.resolution_hint_m={h}"]
                   for dt in (0.002, 0.004, 0.005, 0.008) for h in (0.005, 0.01, 0.02)]
    wall_ms, cpu_ms = render_cost_ms(args.volunteer)
    print(f"renderer alone: {wall_ms:.1f} ms wall, {cpu_ms:.1f} ms CPU per frame")
    print("config | build s | RTF wall | RTF CPU | fz N | depth plant mm | depth image mm")
    for extra in configs:
        scenario = load_scenario(
            args.scenario,
            overrides=[f"volunteer={args.volunteer}", "meshcat.enabled=false",
                       *args.overrides, *extra],
        )
        r = measure(scenario, args.force, args.settle, args.window, args.repeat, args.renderer,
                    args.meshcat)
        label = " ".join(extra + args.overrides) or f"{args.scenario}.yaml"
        print(f"{label} | {r['build_s']:.2f} | {r['rtf_wall']:.2f} | {r['rtf_cpu']:.2f} | "
              f"{r['fz']:.2f} | {r['depth_plant_mm']:.2f} | {r['depth_image_mm']:.2f}",
              flush=True)


if __name__ == "__main__":
    main()
