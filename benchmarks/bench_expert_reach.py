"""Can a long-axis view be had from a placement's contact point at all? (why the expert fails)

The scan controller holds the probe face at its contact point tangentially (the MPC's anchor,
``drake_us.control.mpc``); only the orientation and the force change. For each (volunteer,
placement case) of the examination benchmark this renders the label map on a grid of
orientations at the placement's contact point (yaw about the skin normal -90..90 deg, tilt (fan)
and rock -30..30 deg, relative to the skin normal there; one force) and scores each frame by the
long-axis criterion (kidney fraction >= 0.9 x the volunteer's reference at that force, renal-sinus
fraction >= 0.2, ``drake_us.views``). It reports, per placement: the contact point's distance to
the skin point above the kidney centre (where ``Patient.kidney_long_axis_pose`` stands), whether
any grid orientation passes, how many pass, the best margin ``min(kf / (0.9 ref), sinus / 0.2)``
and the best orientation as the expert's S-frame angles (its rock is clipped at +-20 deg, its
search fan at +-25 deg about the start tilt).

    .venv/bin/python benchmarks/bench_expert_reach.py --volunteers 13,23 --cases 0,1,2,3
        [--force 10] [--step 5] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np


def reach_table(volunteers, cases, seed: int, force: float, step_deg: float) -> list[dict]:
    from drake_us.anatomy import make_patient
    from drake_us.demos.placements import placement_pose_S
    from drake_us.demos.strategy import orientation_angles
    from drake_us.examination.placements import Reachability
    from drake_us.views import (
        kidney_fraction_of,
        label_counts,
        long_axis_reference,
        sinus_fraction,
    )

    yaws = np.radians(np.arange(-90.0, 90.0 + 1e-9, step_deg))
    tilts = np.radians(np.arange(-30.0, 30.0 + 1e-9, step_deg))
    grid = np.array([(y, t, r) for y in yaws for t in tilts for r in tilts])
    out = []
    for v in volunteers:
        patient = make_patient(v)
        ref = long_axis_reference(v)
        R = patient.torso_radius_m
        kf_ref = float(ref.fraction(force))
        placements = Reachability(v).placements(max(cases) + 1, seed).placements
        c = patient.kidney_centre_S
        p_above = patient.skin_point_S(float(c[0]), float(c[1]))
        for case in cases:
            pl = placements[case].placement
            p0 = pl.pose_S(R)[1]
            qs, ps = [], []
            for y, t, r in grid:
                q, p = placement_pose_S(y, t, r, pl.offset_x_m, pl.offset_s_m, R)
                qs.append(q)
                ps.append(p)
            qs, ps = np.array(qs), np.array(ps)
            kf, sf = [], []
            for a in range(0, len(qs), 256):
                _, labels = ref.renderer.render_batch(qs[a:a + 256], ps[a:a + 256],
                                                      np.full(len(qs[a:a + 256]), force))
                cnt = label_counts(labels)
                kf.append(kidney_fraction_of(cnt))
                sf.append(sinus_fraction(counts=cnt))
            kf, sf = np.concatenate(kf), np.concatenate(sf)
            margin = np.minimum(kf / (0.9 * kf_ref), sf / 0.2)
            ok = margin >= 1.0
            i = int(np.argmax(margin))
            yaw_S, fan_S, rock_S = orientation_angles(qs[i])
            out.append({
                "volunteer": v, "case": case, "placement": pl.as_dict(),
                "contact_to_above_kidney_mm": 1000 * float(np.linalg.norm(p0 - p_above)),
                "reference_kidney_fraction": kf_ref, "orientations": int(len(grid)),
                "passing": int(ok.sum()), "best_margin": float(margin[i]),
                "best_kidney_fraction": float(kf[i]), "best_sinus_fraction": float(sf[i]),
                "best_S_deg": [float(np.degrees(a)) for a in (yaw_S, fan_S, rock_S)],
                "passing_within_expert_clip": int(sum(
                    1 for j in np.flatnonzero(ok)
                    if abs(orientation_angles(qs[j])[2]) <= np.radians(20.0))),
            })
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--volunteers", default="13,23")
    ap.add_argument("--cases", default="0,1,2,3")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--force", type=float, default=10.0, help="N")
    ap.add_argument("--step", type=float, default=5.0, help="grid step, deg")
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    vols = [int(x) for x in a.volunteers.split(",")]
    cases = [int(x) for x in a.cases.split(",")]
    t0 = time.perf_counter()
    rows = reach_table(vols, cases, a.seed, a.force, a.step)
    print("| volunteer | case | contact to above-kidney (mm) | orientations passing (of grid) "
          "| within rock +-20 | best margin | best kf / sinus | best yaw, fan, rock (S, deg) |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['volunteer']} | {r['case']} | {r['contact_to_above_kidney_mm']:.1f} | "
              f"{r['passing']} / {r['orientations']} | {r['passing_within_expert_clip']} | "
              f"{r['best_margin']:.2f} | {r['best_kidney_fraction']:.3f} / "
              f"{r['best_sinus_fraction']:.2f} | "
              + ", ".join(f"{x:.0f}" for x in r["best_S_deg"]) + " |")
    print(f"({time.perf_counter() - t0:.0f} s)")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(rows, f, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
