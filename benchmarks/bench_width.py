"""Speed of the encoder at the paper's token width (784) against the recipe's (not a test).

Batch-one feature time (``MaeEncoder.feature_one`` in torch and the compiled numpy kernel the
control loop runs, ``NumpyMaeEncoder.feature_one``; one torch and one BLAS thread) and MAE
training throughput (images/s at batch 32, two threads, the recipe's auxiliary head) for encoder
widths and depths on generated images. Speed does not depend on the weights, so the models are
not trained to convergence; see docs/skills.md for the accuracy ablations.

    .venv/bin/python benchmarks/bench_width.py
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

from drake_us.skills import recipe
from drake_us.skills.inference import NumpyMaeEncoder
from drake_us.skills.mae import MaeEncoder, MaskedAutoencoder
from drake_us.skills.patches import select_fixed_indices
from drake_us.skills.synthetic import make_demo_data


def _latencies(feature_one, images: np.ndarray, frames: int) -> list[float]:
    """Wall seconds of ``frames`` batch-one calls, after 20 warm-up calls."""
    for i in range(20):
        feature_one(images[i])
    lat = []
    for i in range(frames):
        t0 = time.perf_counter()
        feature_one(images[i % len(images)])
        lat.append(time.perf_counter() - t0)
    return lat


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--train-steps", type=int, default=4)
    args = ap.parse_args()
    images, W, _ = make_demo_data(256, seed=0, episodes=2)
    fixed = select_fixed_indices(images)
    tgt = torch.from_numpy(((W - W.mean(0)) / (W.std(0) + 1e-9)).astype(np.float32))
    rows = []
    for dim, depth, heads in ((64, 2, 4), (128, 2, 4), (784, 1, 8), (784, 2, 8)):
        cfg = replace(recipe.MAE_RECIPE, embed_dim=dim, depth=depth, num_heads=heads)
        torch.manual_seed(0)
        model = MaskedAutoencoder(cfg)
        params = int(sum(p.numel() for n, p in model.named_parameters()
                         if not n.startswith(("decoder", "mask_token", "aux_head"))))
        torch.set_num_threads(2)
        opt = torch.optim.AdamW(model.parameters(), lr=1e-4)
        g = torch.Generator().manual_seed(0)
        fixed_t = torch.from_numpy(fixed)
        ts = []
        for s in range(args.train_steps + 1):
            b = torch.from_numpy(images[32 * (s % 8):32 * (s % 8) + 32])
            t0 = time.perf_counter()
            loss = model.loss(b, g, tgt[32 * (s % 8):32 * (s % 8) + 32], fixed_t)
            opt.zero_grad()
            loss.backward()
            opt.step()
            if s:  # the first step warms up
                ts.append(time.perf_counter() - t0)
        enc = MaeEncoder(model.eval(), fixed)
        torch.set_num_threads(1)
        with threadpool_limits(limits=1, user_api="blas"):
            lat = _latencies(enc.feature_one, images, args.frames)
            lat_k = _latencies(NumpyMaeEncoder.from_encoder(enc).feature_one, images,
                               args.frames)
        rows.append({"embed_dim": dim, "depth": depth, "heads": heads, "encoder_params": params,
                     "kernel_feature_one_us_median": 1e6 * float(np.median(lat_k)),
                     "feature_one_us_median": 1e6 * float(np.median(lat)),
                     "feature_one_us_p10": 1e6 * float(np.quantile(lat, 0.1)),
                     "train_images_per_s": 32 / float(np.median(ts))})
        print(json.dumps(rows[-1]), flush=True)
    print(json.dumps({"load_average": os.getloadavg(),
                      "date_utc": time.strftime("%Y-%m-%d %H:%M:%SZ", time.gmtime())}))


if __name__ == "__main__":
    main()
