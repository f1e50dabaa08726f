#!/usr/bin/env python
"""How a state-conditioned skill's force target depends on the measured force it is conditioned
on: the same images and orientations (every 40th frame from frame 60 of six demonstrations of
volunteers 5, 11, 17), the measured fz set to each ``--forces`` value, the predicted fz printed.

    .venv/bin/python benchmarks/probe_force_conditioning.py --data runs/data/placements_fc.h5
"""

from __future__ import annotations

import argparse
from pathlib import Path

import h5py
import numpy as np

from drake_us.resources import examination_model_dir
from drake_us.skills.model import SkillModel


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="runs/data/placements_fc.h5", help="demonstrations (HDF5)")
    ap.add_argument("--model", default=None, help="state-conditioned model (default: the "
                    "shipped examination skill)")
    ap.add_argument("--forces", default="3,5,8,12", help="measured fz values, N")
    args = ap.parse_args()
    if not Path(args.data).is_file():
        ap.error(f"--data {args.data}: no such file")
    model = SkillModel.load(args.model or examination_model_dir(), mc=False)
    if not model.policy.condition_on_state:
        ap.error("the model is not state-conditioned: its force does not read the measurement")
    forces = [float(x) for x in args.forces.split(",")]
    images, w = [], []
    with h5py.File(args.data, "r") as f:
        keys = [k for k in f.keys() if k.startswith(("v05", "v11", "v17"))][:6]
        for k in keys:
            idx = np.arange(60, f[k + "/images"].shape[0], 40)
            images.append(f[k + "/images"][idx])
            w.append(np.c_[f[k + "/quat"][idx], f[k + "/wrench"][idx]])
    images, w = np.concatenate(images), np.concatenate(w)
    V = model.encoder.features(images)
    print(f"{len(V)} frames of {len(keys)} demonstrations; their measured fz median "
          f"{np.median(w[:, 6]):.2f} N")
    for fz in forces:
        w_in = w.copy()
        w_in[:, 6] = fz
        p = model.policy.predict(V, w_in)
        q10, q50, q90 = np.percentile(p.w[:, 6], [10, 50, 90])
        print(f"measured fz {fz:5.1f} N -> predicted fz p10/p50/p90 {q10:.2f} / {q50:.2f} / "
              f"{q90:.2f} N (GMR before adaptation, median {np.median(p.w_gmr[:, 6]):.2f} N); "
              f"stable {p.stable.mean():.2f}")


if __name__ == "__main__":
    main()
