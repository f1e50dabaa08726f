#!/usr/bin/env python
"""Batch feature extraction (training, evaluation): CPU ms per frame of the numpy encoder
(``NumpyMaeEncoder.features``, what ``fit_skill_model`` and the loop run) beside the torch
encoder's (``MaeEncoder.features``) on the same images.

    .venv/bin/python benchmarks/bench_features.py --frames 1024 --repeats 3
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default=None, help="model directory (default: the shipped one)")
    ap.add_argument("--frames", type=int, default=1024, help="images per timed call")
    ap.add_argument("--repeats", type=int, default=3, help="alternating numpy/torch rounds")
    ap.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    args = ap.parse_args()
    if args.frames < 1 or args.repeats < 1:
        ap.error("--frames and --repeats must be >= 1")

    import torch

    from drake_us.resources import default_model_dir
    from drake_us.skills.model import SkillModel

    torch.set_num_threads(args.threads)
    model = SkillModel.load(args.model or default_model_dir(), mc=False)
    enc = model.encoder
    tenc = enc.torch_encoder
    images = np.random.default_rng(0).integers(0, 256, (args.frames, 224, 224), dtype=np.uint8)
    enc.features(images[:8])
    tenc.features(images[:8])
    rows = {"numpy": [], "torch": []}
    for _ in range(args.repeats):
        for name, fn in (("numpy", enc.features), ("torch", tenc.features)):
            c0 = time.process_time()
            fn(images)
            rows[name].append((time.process_time() - c0) / args.frames * 1e3)
    gap = float(np.abs(enc.features(images[:64]) - tenc.features(images[:64])).max())
    report = {"machine": platform.processor() or platform.machine(), "frames": args.frames,
              "cpu_ms_per_frame": {k: {"best": min(v), "all": v} for k, v in rows.items()},
              "max_feature_difference": gap, "date_utc": time.strftime("%Y-%m-%d %H:%M",
                                                                        time.gmtime())}
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
