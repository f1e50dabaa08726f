#!/usr/bin/env python
"""Can a skill's 40-D image feature tell a held view from the rest? (a probe, not a test)

Labels come from the demonstrations alone: a frame is "held" when it lies in its
demonstration's longest still hold (``drake_us.skills.targets.still_hold``, the sonographer
freezing the plane). Volunteers 1-18 train, 19-22 test (23 and 24 are never read). Printed: the
phase the held frames are in (ground truth, for the reader only), the held-out AUC of a balanced
logistic regression and of 25-NN on the standardised feature, and how well 10-NN on the feature
predicts the kidney fraction of the image (ground truth, correlation).

    .venv/bin/python benchmarks/probe_view_score.py --data runs/data/placements_fc.h5
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from sklearn.linear_model import LogisticRegression
from sklearn.metrics import roc_auc_score
from sklearn.neighbors import KNeighborsClassifier, KNeighborsRegressor

from drake_us.demos.dataset import DemoDataset
from drake_us.resources import examination_model_dir
from drake_us.skills.model import SkillModel
from drake_us.skills.targets import still_hold


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="runs/data/placements_fc.h5", help="demonstrations (HDF5)")
    ap.add_argument("--model", default=None, help="model directory (default: the shipped "
                    "examination skill)")
    args = ap.parse_args()
    if not Path(args.data).is_file():
        ap.error(f"--data {args.data}: no such file")
    model = SkillModel.load(args.model or examination_model_dir(), mc=False)
    parts: dict[str, list] = {k: [] for k in ("v", "held", "kf", "phase", "vol")}
    with DemoDataset(args.data) as ds:
        for key in ds.keys():
            d = ds.load(key, truth=True)
            if d.volunteer > 22:
                continue
            held = np.zeros(len(d.quat), bool)
            h = still_hold(d.quat, d.rate_hz)
            if h is not None:
                held[h[0]:h[1]] = True
            parts["v"].append(model.features(d.images))
            parts["held"].append(held)
            parts["kf"].append(d.truth["kidney_fraction"])
            parts["phase"].append(d.truth["phase"].astype(int))
            parts["vol"].append(np.full(held.size, d.volunteer))
    V, held, kf, phase, vol = (np.concatenate(parts[k]) for k in ("v", "held", "kf", "phase",
                                                                   "vol"))
    te = vol >= 19
    tr = ~te
    mu, sd = V[tr].mean(0), V[tr].std(0) + 1e-12
    Z = (V - mu) / sd
    print(f"{V.shape[0]} frames, {held.mean():.1%} held; phases of the held frames "
          f"(ALIGN..SHORT_AXIS): {np.round(np.bincount(phase[held], minlength=6) / held.sum(), 3)}")
    print(f"kidney fraction: held {kf[held].mean():.3f}, others {kf[~held].mean():.3f}")
    lr = LogisticRegression(class_weight="balanced", max_iter=2000).fit(Z[tr], held[tr])
    auc = roc_auc_score(held[te], lr.predict_proba(Z[te])[:, 1])
    print(f"held-out AUC, logistic regression: {auc:.3f}")
    knn = KNeighborsClassifier(25).fit(Z[tr], held[tr])
    print(f"held-out AUC, 25-NN: {roc_auc_score(held[te], knn.predict_proba(Z[te])[:, 1]):.3f}")
    reg = KNeighborsRegressor(10).fit(Z[tr], kf[tr])
    print(f"kidney fraction from 10-NN on the feature, held-out correlation: "
          f"{np.corrcoef(reg.predict(Z[te]), kf[te])[0, 1]:.3f}")


if __name__ == "__main__":
    main()
