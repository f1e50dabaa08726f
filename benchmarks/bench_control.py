"""Solve-time distribution of the hybrid force/orientation MPC on the 7-DoF iiwa 14 arm.

Closed loop against the kinematic contact-spring plant (``tests.control_fixtures``): contact
at 12 N, then a policy-like target stream (orientation and force changing at 10 Hz, within
±20° and 6–20 N) on a breathing patient (±3 mm at 0.25 Hz). Reports the OSQP solve time (the
``Solve`` call: Drake's problem setup + OSQP) and the whole ``step`` (kinematics, estimator,
QP assembly, solve), median / p90 / p99 / max, in milliseconds. Target: solve p99 ≤ 2 ms.

    .venv/bin/python benchmarks/bench_control.py [--ticks 3000] [--arm iiwa14|test]
        [--horizon-steps N] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))  # the test fixtures (tests/control_fixtures.py)


def _arm(kind: str):
    from tests.control_fixtures import load_iiwa14_probe, make_test_arm

    if kind == "iiwa14":
        return load_iiwa14_probe()
    return make_test_arm()


def run(ticks: int, arm_kind: str, horizon_steps: int | None = None, seed: int = 0) -> dict:
    from drake_us.control import HybridForceOrientationMpc, MpcConfig, SupervisorConfig
    from drake_us.geometry import quat_from_axis_angle
    from tests.control_fixtures import KinematicContactSim, solve_probe_pose_ik

    arm = _arm(arm_kind)
    q0 = solve_probe_pose_ik(arm, np.array([0.0, 0.0, 0.004]))
    cfg = MpcConfig() if horizon_steps is None else MpcConfig(horizon_steps=horizon_steps)
    horizon_steps = cfg.horizon_steps
    sup = SupervisorConfig()
    mpc = HybridForceOrientationMpc(
        arm.plant, arm.plant.CreateDefaultContext(), arm.frame_P, arm.X_WS, arm.model_instance,
        config=cfg, period_s=0.01, force_limit_N=sup.force_limit, force_margin_N=sup.force_margin,
    )  # fmt: skip
    sim = KinematicContactSim(
        arm, q0, stiffness=1200.0, damping=10.0, noise_std=0.05, seed=seed,
        surface=lambda t: 0.003 * np.sin(2 * np.pi * 0.25 * t),
    )  # fmt: skip
    rng = np.random.default_rng(seed)
    q, v, w = sim.q, sim.v, sim.measure()
    target, fz_t = np.array([1.0, 0.0, 0.0, 0.0]), 12.0
    solve, solve_cpu, step, iters, forces, statuses = [], [], [], [], [], {}
    warmup = 100
    for i in range(ticks + warmup):
        if i >= 300 and i % 10 == 0:  # new policy prediction at 10 Hz
            axis = rng.normal(size=3)
            axis[2] *= 0.3
            target = quat_from_axis_angle(axis, np.radians(rng.uniform(0, 20)))
            fz_t = float(rng.uniform(6, 20))
        q_cmd, _, d = mpc.step(q, v, w, target, fz_t)
        q, v, w = sim.step(q_cmd)
        if i >= warmup:
            solve.append(d.solve_time_s)
            solve_cpu.append(d.solve_cpu_time_s)
            step.append(d.step_time_s)
            iters.append(d.iterations)
            forces.append(sim.force_S[2])
            statuses[d.status] = statuses.get(d.status, 0) + 1

    def stats(x):
        a = np.asarray(x) * 1e3
        return {
            "median_ms": float(np.median(a)),
            "p90_ms": float(np.percentile(a, 90)),
            "p99_ms": float(np.percentile(a, 99)),
            "max_ms": float(a.max()),
        }

    return {
        "arm": arm_kind,
        "ticks": ticks,
        "horizon_steps": horizon_steps,
        "horizon_dt": cfg.horizon_dt,
        "decision_variables": mpc.n * horizon_steps + 1,
        "solve": stats(solve),
        "solve_cpu": stats(solve_cpu),
        "step": stats(step),
        "osqp_iterations_median": float(np.median(iters)),
        "osqp_iterations_p99": float(np.percentile(iters, 99)),
        "max_normal_force_N": float(np.max(forces)),
        "statuses": statuses,
        "machine": f"{platform.machine()} {os.cpu_count()} CPUs, Python {sys.version.split()[0]}",
        "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime()),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--ticks", type=int, default=3000)
    p.add_argument("--arm", choices=["iiwa14", "test"], default="iiwa14")
    p.add_argument("--horizon-steps", type=int, default=None, help="default: MpcConfig's")
    p.add_argument("--json", type=Path, default=None)
    a = p.parse_args(argv)
    r = run(a.ticks, a.arm, a.horizon_steps)
    print(
        f"MPC on {r['arm']} (N={r['horizon_steps']}, {r['decision_variables']} variables), "
        f"{r['ticks']} ticks: solve median {r['solve']['median_ms']:.3f} ms, "
        f"p99 {r['solve']['p99_ms']:.3f} ms, max {r['solve']['max_ms']:.3f} ms "
        f"(CPU time median {r['solve_cpu']['median_ms']:.3f} ms, "
        f"p99 {r['solve_cpu']['p99_ms']:.3f} ms); "
        f"step median {r['step']['median_ms']:.3f} ms, p99 {r['step']['p99_ms']:.3f} ms; "
        f"OSQP iterations median {r['osqp_iterations_median']:.0f}; "
        f"max force {r['max_normal_force_N']:.2f} N; statuses {r['statuses']}"
    )
    if a.json is not None:
        a.json.write_text(json.dumps(r, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
