"""The MC baseline's best-of-N with and without the pool prior, on the benchmark (not a test).

The shipped model's MC scorer (InfoNCE) ranks N candidates drawn from its training pool by
``s(v, w) + prior_weight · log p̂(w)`` (``drake_us.skills.mc``); ``prior_weight = 0`` is the
uncorrected scorer. For each weight and N: pose / force / torque errors on evenly spaced
intra-patient test frames, the same candidates for every weight (one generator per N).

    .venv/bin/python benchmarks/bench_mc_prior.py --data data/benchmark.h5 [--test-frames 1000]
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

from drake_us.evaluation.metrics import frame_errors
from drake_us.skills.mc import McBaseline
from drake_us.skills.model import SkillModel
from drake_us.skills.pipeline import load_split_arrays
from drake_us.skills.policy import canonical_w


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True)
    ap.add_argument("--model", default="models/skills/default")
    ap.add_argument("--test-frames", type=int, default=1000)
    ap.add_argument("--n", default="50,500,5000", help="comma-separated N")
    ap.add_argument("--weights", default="0,0.5,1", help="comma-separated prior weights")
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    t0 = time.perf_counter()
    model = SkillModel.load(a.model)
    te = load_split_arrays(a.data, "intra-patient", "test")
    st = np.linspace(0, te.w.shape[0] - 1, a.test_frames).astype(np.int64)
    Wt, Vt = canonical_w(te.w[st]), model.encoder.features(te.images[st])
    del te
    arrays = model.mc.get_params_arrays()
    mcs = {w: McBaseline.from_arrays({**model.mc.settings(), "prior_weight": w}, arrays)
           for w in (float(x) for x in a.weights.split(","))}
    rows = []
    for n in (int(x) for x in a.n.split(",")):
        for w, mc in mcs.items():
            rng = np.random.default_rng([0, n])  # the same candidates for every weight
            per = max(1, 20000 // n)
            out = np.empty((Vt.shape[0], 10))
            for s in range(0, Vt.shape[0], per):
                out[s:s + per] = mc.predict(Vt[s:s + per], n, rng)[0]
            e = {k: float(v.mean()) for k, v in frame_errors(out, Wt).items()}
            rows.append({"n": n, "prior_weight": w, **e, "load_average": os.getloadavg()[0],
                         "elapsed_s": time.perf_counter() - t0})
            print(json.dumps(rows[-1]), flush=True)
    if a.json:
        with open(a.json, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
