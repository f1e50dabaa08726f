"""What the images know, and what the paper reported: references the tables are read against.

- :func:`knn_predict`: k-nearest-neighbour regression of ``w`` (DESIGN.md point 8). On 32x32
  downsampled pixels (:func:`downsample32`, 7x7 block means of the 224x224 image) it is the
  reference for how much of ``w`` the images carry; on the 40-D features it says how much of that
  the feature keeps (before the GMM).
- :func:`load_train_pixels`: the 32x32 pixels and ``w`` of a task's training frames, read one
  demonstration at a time (the full-size images of a task are never held at once).
- :data:`PAPER_TABLES`: the paper's Table I (five-task summary) and its supplementary tables
  (inter-gender, inter-age, inter-BMI): mean errors of the MC rows (by N) and the GMM rows (by m),
  so :func:`paper_ratios` can put the paper's GMM/MC ratios beside ours.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from drake_us.demos.dataset import DemoDataset
from drake_us.demos.splits import task_split
from drake_us.skills.policy import canonical_w

KNN_K = 10
SIDE = 32  # 224 / 7


def downsample32(images: NDArray[np.uint8]) -> NDArray[np.float32]:
    """``[B, 224, 224]`` uint8 -> ``[B, 1024]`` float32: 7x7 block means, values in 0..255."""
    x = np.asarray(images)
    if x.ndim != 3 or x.shape[1:] != (224, 224):
        raise ValueError(f"downsample32: expected [B, 224, 224] images, got {x.shape}")
    b = x.shape[0]
    return x.reshape(b, SIDE, 7, SIDE, 7).mean(axis=(2, 4), dtype=np.float32).reshape(b, -1)


def knn_predict(train_x: NDArray, train_w: NDArray, query_x: NDArray, k: int = KNN_K,
                chunk: int = 512) -> NDArray[np.float64]:
    """Mean ``w`` of the ``k`` nearest training rows (Euclidean) of every query row.

    ``w`` rows are ``(q, wrench)``: the neighbours' quaternions (canonical, ``qw >= 0``) are
    averaged and renormalised, the wrenches averaged. Exact search in chunks of queries.
    """
    tx = np.asarray(train_x, dtype=np.float32)
    qx = np.asarray(query_x, dtype=np.float32)
    tw = canonical_w(np.asarray(train_w, dtype=np.float64))
    if tx.ndim != 2 or qx.ndim != 2 or tx.shape[1] != qx.shape[1]:
        raise ValueError(f"knn: train {tx.shape} and query {qx.shape} must be [N, d] alike")
    if tw.shape != (tx.shape[0], 10):
        raise ValueError(f"knn: train_w must be [{tx.shape[0]}, 10], got {tw.shape}")
    k = int(min(k, tx.shape[0]))
    if k < 1:
        raise ValueError("knn: no training rows")
    t2 = (tx.astype(np.float64) ** 2).sum(1).astype(np.float32)
    out = np.empty((qx.shape[0], 10))
    for s in range(0, qx.shape[0], chunk):
        q = qx[s:s + chunk]
        d2 = t2[None, :] - 2.0 * (q @ tx.T)  # |q|^2 is the same for a row's candidates
        nn = np.argpartition(d2, k - 1, axis=1)[:, :k]
        out[s:s + chunk] = tw[nn].mean(axis=1)
    return canonical_w(out)


def load_train_pixels(data: str | Path, task: str) -> tuple[NDArray[np.float32], NDArray]:
    """32x32 pixels ``[N, 1024]`` and ``w [N, 10]`` of task ``task``'s training frames."""

    xs, ws = [], []
    with DemoDataset(data) as ds:
        sp = task_split(task).restrict(ds.keys())
        for key in sp.train:
            d = ds.load(key, images=True)
            xs.append(downsample32(d.images))
            ws.append(np.concatenate([d.quat, d.wrench], axis=1))
    if not xs:
        raise ValueError(f"{data}: holds no training demonstrations of task {task}")
    return np.concatenate(xs), canonical_w(np.concatenate(ws))


# The paper's tables: {table: {row: (pose deg, force N, torque N·m)}} (means; Table I and
# Supplementary #5). Table I is the paper's summary over its five tasks.
PAPER_MC_N = (50, 100, 200, 500, 1000, 2000, 5000, 10000)
PAPER_TABLES: dict[str, dict[str, tuple[float, float, float]]] = {
    "Table I (summary of five tasks)": {
        "mc_50": (27.36, 2.05, 0.14), "mc_100": (26.43, 2.04, 0.14),
        "mc_200": (26.65, 1.94, 0.14), "mc_500": (25.55, 1.98, 0.14),
        "mc_1000": (24.69, 1.92, 0.14), "mc_2000": (27.06, 2.01, 0.13),
        "mc_5000": (23.63, 1.87, 0.13), "mc_10000": (25.24, 2.29, 0.13),
        "gmm_1": (20.63, 1.22, 0.10), "gmm_2": (20.64, 1.21, 0.09), "gmm_3": (20.61, 1.21, 0.09)},
    "inter-gender": {
        "mc_50": (29.3762, 3.0254, 0.2336), "mc_100": (29.0951, 3.0084, 0.2334),
        "mc_200": (29.0945, 2.8858, 0.2301), "mc_500": (29.0272, 2.8912, 0.2257),
        "mc_1000": (29.0807, 2.9387, 0.2256), "mc_2000": (28.4729, 2.9162, 0.2218),
        "mc_5000": (28.7922, 2.9406, 0.2202), "mc_10000": (28.4612, 2.8332, 0.2184),
        "gmm_1": (18.8785, 1.3750, 0.1725), "gmm_2": (18.8595, 1.3757, 0.1725),
        "gmm_3": (18.8063, 1.3750, 0.1725)},
    "inter-age": {
        "mc_50": (27.0115, 2.6255, 0.1848), "mc_100": (26.4910, 2.5866, 0.1843),
        "mc_200": (26.5139, 2.5071, 0.1822), "mc_500": (26.0613, 2.4649, 0.1821),
        "mc_1000": (25.5738, 2.4177, 0.1799), "mc_2000": (25.6432, 2.4564, 0.1792),
        "mc_5000": (25.2520, 2.5137, 0.1782), "mc_10000": (25.2013, 2.4153, 0.1774),
        "gmm_1": (15.5250, 1.3589, 0.1032), "gmm_2": (15.3933, 1.3587, 0.1020),
        "gmm_3": (15.3966, 1.3577, 0.1016)},
    "inter-bmi": {
        "mc_50": (29.8198, 3.7173, 0.2190), "mc_100": (29.8195, 3.7914, 0.2166),
        "mc_200": (29.6394, 3.8630, 0.2171), "mc_500": (29.2037, 3.9510, 0.2172),
        "mc_1000": (28.9146, 4.0550, 0.2131), "mc_2000": (28.8667, 4.0330, 0.2129),
        "mc_5000": (28.6619, 4.0279, 0.2100), "mc_10000": (28.1517, 3.8678, 0.2071),
        "gmm_1": (22.6850, 1.6504, 0.1136), "gmm_2": (22.6639, 1.6589, 0.1145),
        "gmm_3": (22.6475, 1.6620, 0.1151)},
}
PAPER_TABLE_OF_TASK = {"inter-gender": "inter-gender", "inter-age": "inter-age",
                       "inter-bmi": "inter-bmi"}


def paper_ratios(table: str, m: int = 3) -> dict[str, float]:
    """The paper's ``GMM (m sigma) / best MC`` mean-error ratio per error (pose, force, torque)
    and the best MC row's N."""
    t = PAPER_TABLES[table]
    out: dict[str, float] = {}
    for i, e in enumerate(("pose", "force", "torque")):
        best_n = min(PAPER_MC_N, key=lambda n, i=i: t[f"mc_{n}"][i])
        out[e] = t[f"gmm_{m}"][i] / t[f"mc_{best_n}"][i]
        out[f"{e}_best_mc_n"] = float(best_n)
    return out
