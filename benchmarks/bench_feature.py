"""Ablations of the 40-D image feature on the benchmark data set (not a test; JSON lines out).

For each variant: train the MAE (the recipe of ``drake_us.skills.recipe`` with the variant's
changes) on evenly spaced training frames of a task, compute the 40-D features of a training
subset and of evenly spaced test frames, fit the paper's GMM (K = 16, 50-D nodes) and score GMR
and GMM (3 sigma, mass) on the test frames beside the k-NN (k = 10) on 32x32 pixels and on the
features, trained on the same training subset. Also: the MAE's training throughput and the
batch-one feature time.

    .venv/bin/python benchmarks/bench_feature.py --data /path/benchmark.h5 \\
        --variants pure_mae,aux_readout --mae-images 3000 --epochs 3

Variants (name: changes to the recipe): see ``VARIANTS``. ``perimage`` evaluates the
``aux_readout`` model with a per-image random set of 40 visible patches at inference (DESIGN.md
point 2's pitfall); ``postnorm_of_pure`` the pure MAE's weights read after the final norm.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from dataclasses import replace

import numpy as np
import torch
from threadpoolctl import threadpool_limits

from drake_us.evaluation.metrics import frame_errors
from drake_us.evaluation.reference import downsample32, knn_predict
from drake_us.skills import recipe
from drake_us.skills.mae import MaeEncoder, MaskedAutoencoder
from drake_us.skills.patches import (
    gather_patches,
    patchify,
    random_keep_indices,
    select_fixed_indices,
)
from drake_us.skills.pipeline import load_split_arrays
from drake_us.skills.policy import GmmSkillPolicy, canonical_w
from drake_us.skills.training import train_mae

# Each variant names every option it depends on, so a change of the recipe does not silently
# change what a variant measures (the sizes come from the recipe).
_PURE = {"aux_weight": 0.0, "augment": 0.0, "train_mask": "random"}
VARIANTS: dict[str, dict] = {
    "pure_mae": {**_PURE, "feature": "prenorm"},
    "pure_postnorm": {**_PURE, "feature": "postnorm"},
    "pure_mae_readout_decoder": {**_PURE, "feature": "decoder_embed"},
    # the recipe before 2026-12-16: aux head (weight 1) on a learned read-out, gain jitter 0.1
    "aux_readout": {"feature": "readout", "aux_weight": 1.0, "augment": 0.1,
                    "train_mask": "random"},
    "aux_prenorm": {"feature": "prenorm", "aux_weight": 1.0, "augment": 0.1,
                    "train_mask": "random"},
    "aux_postnorm": {"feature": "postnorm", "aux_weight": 1.0, "augment": 0.0,
                     "train_mask": "random"},
    "aux_postnorm_fixed": {"feature": "postnorm", "aux_weight": 1.0, "augment": 0.0,
                           "train_mask": "fixed"},
    "aux3_postnorm_fixed": {"feature": "postnorm", "aux_weight": 3.0, "augment": 0.0,
                            "train_mask": "fixed"},
    "aux10_postnorm_fixed": {"feature": "postnorm", "aux_weight": 10.0, "augment": 0.0,
                             "train_mask": "fixed"},
    # a learned linear read-out of all 40 normed tokens (40 x 40*D), aux head on top
    "aux_linear_fixed": {"feature": "linear", "aux_weight": 1.0, "augment": 0.0,
                         "train_mask": "fixed"},
    "aux3_linear_fixed": {"feature": "linear", "aux_weight": 3.0, "augment": 0.0,
                          "train_mask": "fixed"},
    "aux_linear_pose3": {"feature": "linear", "aux_weight": 1.0, "augment": 0.0,
                         "train_mask": "fixed", "aux_pose_weight": 3.0},
    "aux_linear_w128": {"feature": "linear", "aux_weight": 1.0, "augment": 0.0,
                        "train_mask": "fixed", "embed_dim": 128},
    "aux_linear_w128_pose3": {"feature": "linear", "aux_weight": 1.0, "augment": 0.0,
                              "train_mask": "fixed", "embed_dim": 128, "aux_pose_weight": 3.0},
    "aux_linear_w784_pose3": {"feature": "linear", "aux_weight": 1.0, "augment": 0.0,
                              "train_mask": "fixed", "embed_dim": 784, "num_heads": 8,
                              "depth": 1, "aux_pose_weight": 3.0},
    "aux_linear_d4": {"feature": "linear", "aux_weight": 1.0, "augment": 0.0,
                      "train_mask": "fixed", "depth": 4},
    "aux3_postnorm": {"feature": "postnorm", "aux_weight": 3.0, "augment": 0.0,
                      "train_mask": "random"},
    # raw-pixel reconstruction targets (norm_pix_loss off): the per-patch mean intensity, which
    # the normalised targets remove, has to be predicted for the masked patches
    "pure_postnorm_rawpix": {**_PURE, "feature": "postnorm", "norm_pix_loss": False},
    "aux_postnorm_rawpix": {"feature": "postnorm", "aux_weight": 1.0, "augment": 0.0,
                            "train_mask": "random", "norm_pix_loss": False},
    "aux_postnorm_fixed_rawpix": {"feature": "postnorm", "aux_weight": 1.0, "augment": 0.0,
                                  "train_mask": "fixed", "norm_pix_loss": False},
    "aux_fixed_mask": {"feature": "readout", "aux_weight": 1.0, "augment": 0.1,
                       "train_mask": "fixed"},
    "aux_w128_d2": {"feature": "readout", "aux_weight": 1.0, "augment": 0.1,
                    "embed_dim": 128, "decoder_dim": 64},
    "aux_w64_d4": {"feature": "readout", "aux_weight": 1.0, "augment": 0.1, "depth": 4},
    "aux_w784_d1": {"feature": "readout", "aux_weight": 1.0, "augment": 0.1,
                    "embed_dim": 784, "num_heads": 8, "depth": 1, "decoder_dim": 64},
}


def _errs(w: np.ndarray, wt: np.ndarray) -> dict[str, float]:
    e = frame_errors(w, wt)
    return {"pose_deg": float(e["pose"].mean()), "force_N": float(e["force"].mean()),
            "torque_Nm": float(e["torque"].mean())}


def _score(V: np.ndarray, W: np.ndarray, Vt: np.ndarray, Wt: np.ndarray, n_init: int,
           k: int) -> dict:
    pol = GmmSkillPolicy(n_components=16, n_init=n_init, seed=0).fit(V, W)
    gmr = pol.predict(Vt, adapt=False)
    gmm = pol.predict(Vt, m_sigma=3.0, reading="mass")
    mu, sd = V.mean(0), np.where(V.std(0) > 1e-9, V.std(0), 1.0)
    return {"gmr": _errs(gmr.w_gmr, Wt), "gmm_3sigma_mass": _errs(gmm.w, Wt),
            "unstable_3sigma_mass": float(np.mean(~gmm.stable)),
            "knn_features": _errs(knn_predict((V - mu) / sd, W, (Vt - mu) / sd, k), Wt),
            "feature_std_min": float(V.std(0).min())}


def _feature_time(enc: MaeEncoder, images: np.ndarray, frames: int = 300) -> float:
    torch.set_num_threads(1)
    with threadpool_limits(limits=1, user_api="blas"):
        for i in range(20):
            enc.feature_one(images[i % len(images)])
        ts = []
        for i in range(frames):
            t0 = time.perf_counter()
            enc.feature_one(images[i % len(images)])
            ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True)
    ap.add_argument("--task", default="intra-patient")
    ap.add_argument("--variants", default="pure_mae,aux_readout")
    ap.add_argument("--mae-images", type=int, default=3000, help="MAE training frames")
    ap.add_argument("--epochs", type=int, default=3)
    ap.add_argument("--train-nodes", type=int, default=8000, help="GMM / k-NN training frames")
    ap.add_argument("--test-frames", type=int, default=1500)
    ap.add_argument("--n-init", type=int, default=1)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--fixed-method", default="variance",
                    help="how the 40 inference patches are chosen (select_fixed_indices)")
    ap.add_argument("--json", default=None, help="append JSON lines here")
    ap.add_argument("--set", default="", help="extra MaeConfig changes for every trained "
                    "variant, e.g. aux_weight=3,train_mask=fixed")
    ap.add_argument("--batch-size", type=int, default=None)
    ap.add_argument("--lr", type=float, default=None)
    ap.add_argument("--gmm-references", action="store_true",
                    help="also fit the GMM on two 40-D features that need no training: the 40 "
                         "fixed patches' mean intensities and the first 40 principal "
                         "components of the 32x32 pixels (is the GMM or the feature the "
                         "bottleneck?)")
    ap.add_argument("--save-dir", default=None,
                    help="write each trained variant's weights and fixed patches here "
                         "(<variant>.pt, tensors only)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    extra = {}
    for kv in [x for x in args.set.split(",") if x]:
        k, v = kv.split("=")
        extra[k] = v if k in ("feature", "train_mask") else (
            int(v) if k in ("embed_dim", "depth", "num_heads", "decoder_dim") else float(v))
    t0 = time.perf_counter()
    tr = load_split_arrays(args.data, args.task, "train")
    te = load_split_arrays(args.data, args.task, "test")
    n, nt = tr.w.shape[0], te.w.shape[0]
    sel_mae = np.linspace(0, n - 1, min(n, args.mae_images)).astype(np.int64)
    sel_nodes = np.linspace(0, n - 1, min(n, args.train_nodes)).astype(np.int64)
    sel_test = np.linspace(0, nt - 1, min(nt, args.test_frames)).astype(np.int64)
    W, Wt = canonical_w(tr.w[sel_nodes]), canonical_w(te.w[sel_test])
    imgs_nodes, imgs_test = tr.images[sel_nodes], te.images[sel_test]
    wc = canonical_w(tr.w)
    fixed = select_fixed_indices(tr.images, 40, method=args.fixed_method, seed=args.seed,
                                 w=wc, groups=tr.episode)
    targets = (wc - wc.mean(0)) / np.where(wc.std(0) > 1e-9, wc.std(0), 1.0)
    mean_w = canonical_w(wc.mean(0)[None])
    base = {"task": args.task, "train_frames": int(n), "test_frames_used": int(sel_test.size),
            "train_nodes_used": int(sel_nodes.size), "mae_images": int(sel_mae.size),
            "epochs": args.epochs, "fixed_method": args.fixed_method,
            "fixed": fixed.tolist(), "load_s": time.perf_counter() - t0}
    px = knn_predict(downsample32(imgs_nodes), W, downsample32(imgs_test), 10)
    ref = {"knn_pixels": _errs(px, Wt), "mean": _errs(np.repeat(mean_w, Wt.shape[0], 0), Wt),
           "knn_pixels_all_train": _errs(knn_predict(
               np.concatenate([downsample32(tr.images[s:s + 4096])
                               for s in range(0, n, 4096)]), wc, downsample32(imgs_test), 10),
               Wt)}
    if args.gmm_references:
        def patch_means(images: np.ndarray) -> np.ndarray:
            b = images.shape[0]
            p = images.reshape(b, 8, 28, 8, 28).mean(axis=(2, 4)).reshape(b, 64)
            return p[:, fixed].astype(np.float64)

        Pn = downsample32(imgs_nodes).astype(np.float64)
        Pt = downsample32(imgs_test).astype(np.float64)
        mu = Pn.mean(0)
        _, _, vt = np.linalg.svd(Pn - mu, full_matrices=False)
        for key, (Fv, Ft) in {"patch_means": (patch_means(imgs_nodes), patch_means(imgs_test)),
                              "pixels_pca40": ((Pn - mu) @ vt[:40].T, (Pt - mu) @ vt[:40].T)
                              }.items():
            ref[f"gmm_on_{key}"] = _score(Fv, W, Ft, Wt, args.n_init, 10)
    print(json.dumps({**base, "references": ref}), flush=True)
    out = [{**base, "references": ref}]
    models: dict[str, MaskedAutoencoder] = {}
    for name in [v for v in args.variants.split(",") if v]:
        if name in ("perimage", "postnorm_of_pure"):
            src = "aux_readout" if name == "perimage" else "pure_mae"
            if src not in models:
                raise SystemExit(f"variant {name} needs {src} earlier in --variants")
            model = models[src]
            if name == "postnorm_of_pure":
                m2 = MaskedAutoencoder(replace(model.config, feature="postnorm"))
                m2.load_state_dict(model.state_dict())
                enc = MaeEncoder(m2.eval(), fixed)
                V, Vt = enc.features(imgs_nodes), enc.features(imgs_test)
            else:
                g = torch.Generator().manual_seed(1)

                def per_image(images: np.ndarray, model=model, g=g) -> np.ndarray:
                    outv = []
                    with torch.inference_mode():
                        for s in range(0, images.shape[0], 256):
                            p = patchify(torch.from_numpy(images[s:s + 256]).float() / 255.0)
                            keep, _ = random_keep_indices(p.shape[0], g, 40)
                            outv.append(model.features(gather_patches(p, keep), keep).numpy())
                    return np.concatenate(outv).astype(np.float64)

                V, Vt = per_image(imgs_nodes), per_image(imgs_test)
            row = {**base, "variant": name, **_score(V, W, Vt, Wt, args.n_init, 10)}
            print(json.dumps(row), flush=True)
            out.append(row)
            continue
        cfg = replace(recipe.MAE_RECIPE, **{**VARIANTS[name], **extra})
        tc = replace(recipe.MAE_TRAIN_RECIPE, epochs=args.epochs, seed=args.seed,
                     **{k: v for k, v in (("batch_size", args.batch_size), ("lr", args.lr))
                        if v is not None})
        torch.set_num_threads(args.threads)
        t1 = time.perf_counter()
        model, hist = train_mae(tr.images[sel_mae], cfg, tc, progress=False,
                                targets=targets[sel_mae], fixed_indices=fixed)
        train_s = time.perf_counter() - t1
        models[name] = model
        if args.save_dir:
            os.makedirs(args.save_dir, exist_ok=True)
            torch.save({"model": model.state_dict(), "fixed": torch.from_numpy(fixed),
                        "config": json.dumps(cfg.to_dict())},
                       os.path.join(args.save_dir, f"{name}.pt"))
        enc = MaeEncoder(model, fixed)
        t2 = time.perf_counter()
        V, Vt = enc.features(imgs_nodes), enc.features(imgs_test)
        feat_s = time.perf_counter() - t2
        lat = _feature_time(enc, imgs_test)
        torch.set_num_threads(args.threads)
        t3 = time.perf_counter()
        scores = _score(V, W, Vt, Wt, args.n_init, 10)
        row = {**base, "variant": name, "config": cfg.to_dict(), "train": tc.to_dict(),
               "loss": hist,
               "train_s": train_s, "train_images_per_s": sel_mae.size * args.epochs / train_s,
               "features_per_s": (V.shape[0] + Vt.shape[0]) / feat_s,
               "feature_one_us": 1e6 * lat,
               "params": int(sum(p.numel() for p in model.parameters())),
               **scores, "score_s": time.perf_counter() - t3, "threads": args.threads,
               "load_average": os.getloadavg()}
        print(json.dumps(row), flush=True)
        out.append(row)
    if args.json:
        with open(args.json, "a") as f:
            for r in out:
                f.write(json.dumps(r) + "\n")


if __name__ == "__main__":
    main()
