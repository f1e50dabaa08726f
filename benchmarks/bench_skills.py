"""Speed of the skill-learning stack on this machine (not a test; prints a JSON report).

Measures, on generated images (``drake_us.skills.synthetic``) and a quickly trained model with
the default sizes:

- the full prediction step, image in, ``w`` out (MAE encoder + GMR + evaluation + adaptation),
  batch of one: median seconds per frame and FPS (DESIGN.md point 6);
- the MC baseline's step (same encoder + best of N = 50 by default) in the same run, and the
  ratio (the paper: 305 vs 66 FPS);
- training throughput (MAE images/s, GMM fit and MC fit time for a given number of nodes) and
  the extrapolated time to train on a data set of ``--full-frames`` training frames.

    .venv/bin/python benchmarks/bench_skills.py            # about 1-2 minutes on 2 cores
    .venv/bin/python benchmarks/bench_skills.py --model models/skills/default
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from dataclasses import replace

import numpy as np
import torch
from threadpoolctl import threadpool_limits

from drake_us.skills import recipe
from drake_us.skills.mae import MaeConfig
from drake_us.skills.model import SkillModel
from drake_us.skills.pipeline import fit_skill_model
from drake_us.skills.synthetic import make_demo_data
from drake_us.skills.training import MaeTrainConfig


def _time_steps(fn, images: np.ndarray, frames: int, evict: np.ndarray | None = None
                ) -> np.ndarray:
    """Wall time of each call; with ``evict``, that array is read before every call (the
    caches then hold other data, as in the closed loop, where the physics runs between two
    images)."""
    for i in range(50):
        fn(images[i % len(images)])
    ts = np.empty(frames)
    for i in range(frames):
        img = images[i % len(images)]
        if evict is not None:
            evict.sum()
        t0 = time.perf_counter()
        fn(img)
        ts[i] = time.perf_counter() - t0
    return ts


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default=None, help="time this model directory instead")
    ap.add_argument("--frames", type=int, default=3000, help="timed frames per method and round")
    ap.add_argument("--rounds", type=int, default=3, help="alternating GMM/MC timing rounds")
    ap.add_argument("--train-images", type=int, default=2000, help="generated training frames")
    ap.add_argument("--epochs", type=int, default=1, help="MAE epochs of the quick model")
    ap.add_argument("--mc-n", type=int, default=50)
    ap.add_argument("--threads", type=int, default=1, help="torch threads while timing steps")
    ap.add_argument("--full-frames", type=int, default=42857,
                    help="training frames of the full task (intra-patient: ~4/5 of 53,571)")
    ap.add_argument("--full-mae-images", type=int, default=None,
                    help="frames the MAE would train on (default: --full-frames)")
    ap.add_argument("--full-epochs", type=int, default=8, help="MAE epochs of a full training")
    ap.add_argument("--json", default=None, help="also write the report here")
    ap.add_argument("--evict-mb", type=float, default=64.0,
                    help="also time the full step with the caches evicted before each call by "
                         "reading this many MB (the closed loop's situation; 0: skip)")
    ap.add_argument("--sweep", action="store_true",
                    help="instead: encoder size sweep (batch-one latency, linear-probe R^2)")
    ap.add_argument("--readings", action="store_true",
                    help="instead: held-out error and unstable fraction per m-sigma reading")
    args = ap.parse_args()
    if args.sweep:
        return size_sweep(args)
    if args.readings:
        return readings_eval(args)

    report: dict = {"machine": platform.processor() or platform.machine(),
                    "torch": torch.__version__, "threads_timing": args.threads,
                    "date_utc": time.strftime("%Y-%m-%d %H:%M:%SZ", time.gmtime())}
    images, W, ep = make_demo_data(args.train_images, seed=0, episodes=8)
    if args.model:
        model = SkillModel.load(args.model)
        report["model"] = args.model
    else:
        torch.set_num_threads(2)
        model = fit_skill_model(images, W, ep, mae_config=recipe.MAE_RECIPE,
                                mae_train=replace(recipe.MAE_TRAIN_RECIPE, epochs=args.epochs),
                                mc_kwargs={"hidden": recipe.MC_HIDDEN}, bic_ks=(),
                                progress=False)
        tr = model.metadata["training"]
        n = tr["n_frames"]
        mae_rate = tr["mae"]["n_images"] * args.epochs / tr["mae"]["seconds"]
        full_mae = args.full_mae_images or args.full_frames
        scale = args.full_frames / n
        est = {"mae_s": full_mae * args.full_epochs / mae_rate,
               "features_s": tr["features"]["seconds"] * scale,
               "gmm_s": tr["policy"]["seconds"] * scale,
               "mc_s": tr["mc"]["seconds"] * scale}
        est["total_s"] = sum(est.values())
        report["training"] = {
            "frames": n, "mae_images_per_s": mae_rate,
            "features_s": tr["features"]["seconds"], "gmm_fit_s": tr["policy"]["seconds"],
            "gmm_n_iter": tr["policy"]["n_iter"], "mc_fit_s": tr["mc"]["seconds"],
            "extrapolated_full": {"frames": args.full_frames, "mae_images": full_mae,
                                  "mae_epochs": args.full_epochs, **est}}
    torch.set_num_threads(args.threads)
    # Numpy's BLAS too: at batch one, products split over threads only add waiting.
    threadpool_limits(limits=args.threads, user_api="blas")
    assert model.mc is not None, "the model has no MC baseline"
    n_mc = args.mc_n

    def gmm_step(img):
        return model.predict_one(img)

    def mc_step(img):
        return model.mc.predict(model.encoder.feature_one(img)[None], n_mc)

    def enc_step(img):
        return model.encoder.feature_one(img)

    test_imgs = make_demo_data(200, seed=99)[0]
    v = model.encoder.features(test_imgs[:1])
    ts = {"gmm": [], "mc": [], "encoder": []}
    for _ in range(args.rounds):
        ts["gmm"].append(_time_steps(gmm_step, test_imgs, args.frames))
        ts["mc"].append(_time_steps(mc_step, test_imgs, args.frames))
        ts["encoder"].append(_time_steps(enc_step, test_imgs, args.frames // 2))
    enc_t = getattr(model.encoder, "torch_encoder", None)
    if enc_t is not None:  # a loaded model runs the numpy encoder: time the torch one beside it
        ts["encoder_torch"] = [_time_steps(enc_t.feature_one, test_imgs, args.frames // 2)
                               for _ in range(args.rounds)]
    if args.evict_mb > 0:
        junk = np.ones(int(args.evict_mb * 2**20 / 8))
        ts["gmm_cold_cache"] = [_time_steps(gmm_step, test_imgs, args.frames // 3, junk)
                                for _ in range(args.rounds)]
    pol = _time_steps(lambda _img: model.policy.predict(v), test_imgs, args.frames)
    out = {}
    for k, parts in ts.items():
        a = np.concatenate(parts)
        med = float(np.median(a))
        out[k] = {"median_us": 1e6 * med, "p10_us": 1e6 * float(np.quantile(a, 0.1)),
                  "p90_us": 1e6 * float(np.quantile(a, 0.9)), "fps_median": 1.0 / med}
    out["policy_only"] = {"median_us": 1e6 * float(np.median(pol))}
    out["gmm_over_mc_fps_ratio"] = out["gmm"]["fps_median"] / out["mc"]["fps_median"]
    out["mc_n"] = n_mc
    for n in (1000, 10000):
        t = _time_steps(lambda img, n=n: model.mc.predict(model.encoder.feature_one(img)[None], n),
                        test_imgs, 200)
        out[f"mc_n{n}_fps_median"] = 1.0 / float(np.median(t))
    out["encoder_kind"] = type(model.encoder).__name__
    report["prediction_step"] = out
    report["load_average"] = os.getloadavg()
    text = json.dumps(report, indent=2)
    print(text)
    if args.json:
        with open(args.json, "w") as f:
            f.write(text + "\n")


def readings_eval(args: argparse.Namespace) -> None:
    """Generated data, held-out episodes: pose/force error of GMR alone, of each m-sigma reading
    with adaptation, and of MC (N = --mc-n); the unstable fraction of each reading."""
    from drake_us.geometry import quat_geodesic_deg

    images, W, ep = make_demo_data(args.train_images, seed=0, episodes=10)
    test, Wt, _ = make_demo_data(600, seed=11, episodes=3)
    torch.set_num_threads(2)
    model = fit_skill_model(images, W, ep, mae_config=recipe.MAE_RECIPE,
                            mae_train=replace(recipe.MAE_TRAIN_RECIPE, epochs=args.epochs),
                            mc_kwargs={"hidden": recipe.MC_HIDDEN}, bic_ks=(), progress=False)
    V = model.features(test)

    def errs(w):
        return {"pose_deg": float(np.mean(quat_geodesic_deg(w[:, :4], Wt[:, :4]))),
                "force_N": float(np.mean(np.linalg.norm(w[:, 4:7] - Wt[:, 4:7], axis=1))),
                "torque_Nm": float(np.mean(np.linalg.norm(w[:, 7:] - Wt[:, 7:], axis=1)))}

    rows = {"gmr_only": errs(model.policy.predict(V, adapt=False).w)}
    for reading in ("literal", "mass"):
        for m in (1.0, 2.0, 3.0):
            p = model.policy.predict(V, m_sigma=m, reading=reading)
            rows[f"{reading}_{m:g}sigma"] = {**errs(p.w), "unstable": float(1 - p.stable.mean())}
    rows[f"mc_n{args.mc_n}"] = errs(model.mc.predict(V, args.mc_n,
                                                     rng=np.random.default_rng(0))[0])
    mean_w = W.mean(0)
    mean_w[:4] /= np.linalg.norm(mean_w[:4])
    rows["mean_w"] = errs(np.tile(mean_w, (len(Wt), 1)))
    text = json.dumps(rows, indent=2)
    print(text)
    if args.json:
        with open(args.json, "w") as f:
            f.write(text + "\n")


def size_sweep(args: argparse.Namespace) -> None:
    """Latency of the batch-one feature and quality of a linear probe for several sizes."""
    from sklearn.linear_model import Ridge

    from drake_us.skills.mae import MaeEncoder
    from drake_us.skills.patches import select_fixed_indices
    from drake_us.skills.training import train_mae

    images, W, _ = make_demo_data(args.train_images, seed=0, episodes=8)
    test_imgs, Wt, _ = make_demo_data(500, seed=7, episodes=2)
    rows = []
    for dim, depth in ((32, 1), (64, 1), (64, 2), (96, 2), (128, 2), (128, 4), (784, 1)):
        cfg = MaeConfig(embed_dim=dim, depth=depth, decoder_dim=min(dim, 64),
                        num_heads=8 if dim % 8 == 0 and dim > 128 else 4)
        torch.set_num_threads(2)
        t0 = time.perf_counter()
        model, hist = train_mae(images, cfg, MaeTrainConfig(epochs=args.epochs), progress=False)
        train_s = time.perf_counter() - t0
        enc = MaeEncoder(model, select_fixed_indices(images))
        V, Vt = enc.features(images), enc.features(test_imgs)
        pred = Ridge(alpha=1.0).fit(V, W).predict(Vt)
        r2 = 1 - ((pred - Wt) ** 2).sum(0) / ((Wt - W.mean(0)) ** 2).sum(0)
        torch.set_num_threads(args.threads)
        with threadpool_limits(limits=args.threads, user_api="blas"):
            lat = np.median(_time_steps(enc.feature_one, test_imgs, 2000))
        rows.append({"embed_dim": dim, "depth": depth, "train_images_per_s":
                     args.train_images * args.epochs / train_s, "final_loss": hist[-1],
                     "feature_one_us": 1e6 * float(lat),
                     "probe_r2_quat_mean": float(np.mean(r2[1:3])),
                     "probe_r2_fz": float(r2[6])})
        print(json.dumps(rows[-1]), flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"sweep": rows, "load_average": os.getloadavg()}, f, indent=2)


if __name__ == "__main__":
    main()
