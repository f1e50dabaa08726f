"""The MC baseline's best-of-N against N for each scorer objective, intra-patient (not a test).

On a data set's intra-patient task: the 40-D features of a fixed encoder (default the shipped
model's, ``models/skills/default``, so no MAE is trained here) for the training frames (at most
``--train-nodes`` evenly spaced, as the recipe fits the MC on) and for ``--test-frames`` evenly
spaced test frames; then one MC scorer per objective (``drake_us.skills.mc``: ``infonce``,
``similarity``, ``kernel``; the recipe's MLP and epochs unless overridden) and its best of N
for every N, each N with the same candidates for every objective (one generator per N) and every
objective on the same test frames. Beside them, from the same run: the training mean of ``w``
and k-NN (k = 10) on the standardised features. For each objective, MC at the largest N
against every smaller N is a paired Wilcoxon test on the per-frame errors
(``drake_us.evaluation.report.paired_compare``).

    nice -n 10 .venv/bin/python benchmarks/bench_mc_objectives.py --data runs/data/small.h5 \\
        --json runs/mc_objectives.json

One JSON line per (objective, N) on stdout; ``--json`` writes all rows with the settings, the
machine and the load average. Features are cached in ``--cache`` (an ``.npz``; keyed by data
file, model and frame counts) so a rerun with other scorer settings skips the encoder.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import time
from pathlib import Path

import numpy as np
import torch

from drake_us.evaluation.metrics import frame_errors
from drake_us.evaluation.reference import knn_predict
from drake_us.evaluation.report import paired_compare
from drake_us.skills import recipe
from drake_us.skills.mc import OBJECTIVES, McBaseline
from drake_us.skills.model import SkillModel
from drake_us.skills.pipeline import evenly_spaced, load_split_arrays
from drake_us.skills.policy import canonical_w

CHUNK = 20_000  # rows x candidates per predict call


def _features(data: str, model_dir: str, train_nodes: int, test_frames: int, cache: Path
              ) -> dict[str, np.ndarray]:
    st = os.stat(data)
    key = hashlib.sha256(json.dumps([os.path.abspath(data), st.st_size, st.st_mtime,
                                     os.path.abspath(model_dir), train_nodes, test_frames, 2]
                                    ).encode()).hexdigest()[:16]
    if cache.is_file():
        with np.load(cache, allow_pickle=False) as z:
            if str(z["key"]) == key:
                return {k: z[k] for k in ("Vtr", "Wtr", "Etr", "Vte", "Wte")}
    enc = SkillModel.load(model_dir).encoder
    out = {}
    for part, n in (("train", train_nodes), ("test", test_frames)):
        arr = load_split_arrays(data, "intra-patient", part)
        sel = evenly_spaced(arr.w.shape[0], n)
        out["V" + part[:2]] = enc.features(arr.images[sel])
        out["W" + part[:2]] = canonical_w(arr.w[sel])
        out["E" + part[:2]] = arr.episode[sel]
        del arr
    cache.parent.mkdir(parents=True, exist_ok=True)
    np.savez(cache, key=np.array(key), **out)
    return out


def _best_of_n(mc: McBaseline, V: np.ndarray, n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng([seed, n])
    per = max(1, CHUNK // n)
    out = np.empty((V.shape[0], 10))
    for s in range(0, V.shape[0], per):
        out[s:s + per] = mc.predict(V[s:s + per], n, rng)[0]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True)
    ap.add_argument("--model", default="models/skills/default",
                    help="the encoder's model directory (its MC scorer is not used)")
    ap.add_argument("--train-nodes", type=int, default=recipe.GMM_MAX_NODES or 20000)
    ap.add_argument("--test-frames", type=int, default=1000)
    ap.add_argument("--n", default="10,50,200,1000,10000", help="comma-separated N")
    ap.add_argument("--objectives", default=",".join(OBJECTIVES))
    ap.add_argument("--epochs", type=int, default=recipe.MC_EPOCHS)
    ap.add_argument("--hidden", default=",".join(str(h) for h in recipe.MC_HIDDEN))
    ap.add_argument("--kernel-width", type=float, default=None,
                    help="kernel objective's width (default: McBaseline's)")
    ap.add_argument("--validation", action="store_true",
                    help="select settings without the test frames: fit on the training nodes "
                         "of all but each volunteer's last training demonstration, measure on "
                         "(at most --test-frames evenly spaced of) those last demonstrations")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (training)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cache", type=Path, default=Path("runs/mc_objectives_features.npz"))
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    t0 = time.perf_counter()
    f = _features(a.data, a.model, a.train_nodes, a.test_frames, a.cache)
    feat_s = time.perf_counter() - t0
    Vtr, Wtr, Vte, Wte = f["Vtr"], f["Wtr"], f["Vte"], f["Wte"]
    if a.validation:
        demo = f["Etr"] % 1000
        held = demo == demo.max()
        sel = np.flatnonzero(held)[evenly_spaced(int(held.sum()), a.test_frames)]
        Vte, Wte, Vtr, Wtr = Vtr[sel], Wtr[sel], Vtr[~held], Wtr[~held]
    ns = [int(x) for x in a.n.split(",")]
    hidden = tuple(int(h) for h in a.hidden.split(","))
    base: dict[str, dict[str, float]] = {}
    mean_w = canonical_w(Wtr.mean(0, keepdims=True))
    base["training mean"] = {k: float(v.mean()) for k, v in
                             frame_errors(np.repeat(mean_w, len(Wte), 0), Wte).items()}
    mu, sd = Vtr.mean(0), np.where(Vtr.std(0) > 1e-9, Vtr.std(0), 1.0)
    base["k-NN (k=10) on the features"] = {
        k: float(v.mean()) for k, v in
        frame_errors(knn_predict((Vtr - mu) / sd, Wtr, (Vte - mu) / sd, 10), Wte).items()}
    print(json.dumps({"baselines": base, "features_s": feat_s}), flush=True)
    rows, checks = [], {}
    for obj in a.objectives.split(","):
        kw = {} if a.kernel_width is None else {"kernel_width": a.kernel_width}
        t = time.perf_counter()
        mc = McBaseline(hidden=hidden, epochs=a.epochs, seed=a.seed, objective=obj,
                        **kw).fit(Vtr, Wtr)
        fit_s = time.perf_counter() - t
        per_frame = {}
        for n in ns:
            t = time.perf_counter()
            e = frame_errors(_best_of_n(mc, Vte, n, a.seed), Wte)
            per_frame[n] = e
            rows.append({"objective": obj, "n": n,
                         **{k: float(v.mean()) for k, v in e.items()},
                         "fit_s": fit_s, "predict_s": time.perf_counter() - t,
                         "load_average": os.getloadavg()[0]})
            print(json.dumps(rows[-1]), flush=True)
        hi = max(ns)
        checks[obj] = {f"n{hi}_minus_n{lo}": {k: paired_compare(per_frame[hi][k],
                                                                per_frame[lo][k])
                                              for k in ("pose", "force", "torque")}
                       for lo in ns if lo < hi}
        print(json.dumps({"objective": obj, "paired": checks[obj]}), flush=True)
        del mc
    if a.json:
        Path(a.json).write_text(json.dumps(
            {"args": vars(a) | {"cache": str(a.cache)}, "baselines": base, "rows": rows,
             "largest_n_minus_smaller_n": checks,
             "frames": "validation (held-out training demos)" if a.validation else "test",
             "train_nodes": int(len(Wtr)),
             "test_frames": int(len(Wte)), "features_s": feat_s,
             "machine": f"{os.cpu_count()}-core CPU ({platform.machine()})",
             "date_utc": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
             "elapsed_s": time.perf_counter() - t0}, indent=1) + "\n")


if __name__ == "__main__":
    main()
