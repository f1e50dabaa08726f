"""The shipped model's encoder on the benchmark: its feature read before and after the final norm,
and the MC scorer's two objectives at N = 50 ... 10,000 (not a test; JSON lines out).

On evenly spaced intra-patient training frames (``--train-nodes``) and test frames
(``--test-frames``): the 40-D feature of the shipped encoder summed before the final norm (what
it ships, ``prenorm``) and after it (``postnorm``: the LayerNorm's *learned* scale makes that sum
a learned linear read-out), each with the paper's GMM (K = 16, one EM start; GMR and 3 sigma
mass) and a k-NN (k = 10); then MC scorers (``similarity`` and ``infonce``) trained on the
``prenorm`` training features, best of N on the same test frames.

    .venv/bin/python benchmarks/bench_shipped_feature.py --data /path/benchmark.h5
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np
import torch

from drake_us.evaluation.metrics import frame_errors
from drake_us.evaluation.reference import knn_predict
from drake_us.skills.mc import McBaseline
from drake_us.skills.model import SkillModel
from drake_us.skills.pipeline import load_split_arrays
from drake_us.skills.policy import GmmSkillPolicy, canonical_w

PAPER_N = (50, 100, 200, 500, 1000, 2000, 5000, 10000)


def _errs(w: np.ndarray, wt: np.ndarray) -> dict[str, float]:
    e = frame_errors(w, wt)
    return {k: float(v.mean()) for k, v in e.items()}


def _features(model: SkillModel, images: np.ndarray) -> dict[str, np.ndarray]:
    enc = model.encoder
    out: dict[str, list] = {"prenorm": [], "postnorm": []}
    with torch.inference_mode():
        for s in range(0, images.shape[0], 256):
            tok = enc.model.encode(enc._kept_patches(images[s:s + 256]), enc._idx_t)
            out["prenorm"].append(tok.sum(-1).double().numpy())
            out["postnorm"].append(enc.model.norm(tok).sum(-1).double().numpy())
    return {k: np.concatenate(v) for k, v in out.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True)
    ap.add_argument("--model", default="models/skills/default")
    ap.add_argument("--train-nodes", type=int, default=10000)
    ap.add_argument("--test-frames", type=int, default=1000)
    ap.add_argument("--mc-epochs", type=int, default=8)
    ap.add_argument("--skip-mc", action="store_true")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    torch.set_num_threads(2)
    t0 = time.perf_counter()
    model = SkillModel.load(args.model)
    tr = load_split_arrays(args.data, "intra-patient", "train")
    te = load_split_arrays(args.data, "intra-patient", "test")
    sn = np.linspace(0, tr.w.shape[0] - 1, args.train_nodes).astype(np.int64)
    st = np.linspace(0, te.w.shape[0] - 1, args.test_frames).astype(np.int64)
    W, Wt = canonical_w(tr.w[sn]), canonical_w(te.w[st])
    F, Ft = _features(model, tr.images[sn]), _features(model, te.images[st])
    del tr, te
    rows = [{"what": "setup", "train_nodes": int(sn.size), "test_frames": int(st.size),
             "seconds": time.perf_counter() - t0}]
    print(json.dumps(rows[-1]), flush=True)

    def emit(r: dict) -> None:
        rows.append({**r, "load_average": os.getloadavg()})
        print(json.dumps(rows[-1]), flush=True)

    for name in ("postnorm", "prenorm"):
        V, Vt = F[name], Ft[name]
        pol = GmmSkillPolicy(n_components=16, n_init=1, seed=0).fit(V, W)
        mu, sd = V.mean(0), np.where(V.std(0) > 1e-9, V.std(0), 1.0)
        emit({"what": f"feature_{name}", "gmr": _errs(pol.predict(Vt, adapt=False).w_gmr, Wt),
              "gmm_3sigma_mass": _errs(pol.predict(Vt, m_sigma=3.0, reading="mass").w, Wt),
              "knn": _errs(knn_predict((V - mu) / sd, W, (Vt - mu) / sd, 10), Wt),
              "feature_std_min": float(V.std(0).min())})
    if args.skip_mc:
        return
    V, Vt = F["prenorm"], Ft["prenorm"]
    for obj in ("similarity", "infonce"):
        t = time.perf_counter()
        mc = McBaseline(hidden=(128, 128), epochs=args.mc_epochs, objective=obj,
                        seed=0).fit(V, W)
        res = {}
        for n in PAPER_N:
            rows_per = max(1, 20000 // n)
            out = np.empty((Vt.shape[0], 10))
            rng = np.random.default_rng([0, n])
            for s in range(0, Vt.shape[0], rows_per):
                out[s:s + rows_per] = mc.predict(Vt[s:s + rows_per], n, rng)[0]
            res[str(n)] = _errs(out, Wt)
        emit({"what": f"mc_{obj}", "seconds": time.perf_counter() - t, "by_n": res})
    if args.json:
        with open(args.json, "a") as f:
            for r in rows:
                f.write(json.dumps(r) + "\n")


if __name__ == "__main__":
    main()
