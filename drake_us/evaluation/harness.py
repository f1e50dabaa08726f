"""The evaluation of one task: every method's errors on the test frames, FPS, unstable fractions.

Every row of the main table is scored on the same frames: all test frames or the same evenly
spaced subset (``MeasureSettings.eval_frames``). Methods (the paper's Table I, plus what
DESIGN.md and the issue add):

- ``mc_<N>``: the MC baseline, best of N candidates (batched);
- ``gmm_<m>sigma_<reading>``: the GMM policy (GMR + m-sigma evaluation + adaptation) with both
  readings of the region (DESIGN.md point 4);
- ``gmr``: plain GMR without evaluation/adaptation (what adaptation changes);
- ``knn_pixels`` / ``knn_features``: k-NN (k = 10) regression on 32x32 pixels (what the image
  knows, DESIGN.md point 8) and on the 40-D features (what the feature keeps), over every
  training frame;
- ``mean``: the training mean of ``w`` for every frame (the floor any learner must beat).

``info["coverage"]``: per m and reading, the measured fraction of held-out *true* nodes
``(v, w)`` (and of training nodes) inside some component's m-sigma region, beside the nominal
probability mass, and the fraction of GMR predictions ``(v, ŵ)`` judged stable.

Beyond the paper (``state_rows``): on consecutive test-frame pairs within a demonstration,
predicting ``w_{t+1}`` from ``(x_t, w_t)`` with the state-conditioned policy (teacher-forced and
in a rollout that feeds its own predictions back), each with and without adaptation, against the
image-only GMR's ``ŵ(x_t)`` and the zero-order hold ``w_t``.

FPS is the full prediction step, image in, ``w`` out, encoder included, batch of one, median over
the timed frames; every method is timed in the same process on the same (evenly spaced) frames.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.special import erf

from drake_us.demos.dataset import DemoDataset
from drake_us.demos.splits import task_split
from drake_us.evaluation.metrics import ERROR_NAMES, fps_from_seconds, frame_errors, summarize
from drake_us.evaluation.models import EvaluationError, TaskModels
from drake_us.evaluation.reference import downsample32, knn_predict, load_train_pixels
from drake_us.evaluation.settings import MeasureSettings
from drake_us.skills.policy import canonical_w, make_transitions

MC_CHUNK_ELEMENTS = 20_000  # rows x candidates per MC scoring chunk (bounds memory, cache-sized)


@dataclass
class TestData:
    """A task's test frames: features (from the task's own encoder), true ``w``, episode ids, and
    the raw images of the frames used for timing."""

    V: NDArray[np.float64]
    W: NDArray[np.float64]
    episode: NDArray[np.int64]
    timing_images: NDArray[np.uint8]
    timing_index: NDArray[np.int64]
    keys: list[tuple[int, int]]
    eval_index: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, np.int64))
    eval_pixels: NDArray[np.float32] | None = None


@dataclass
class MethodResult:
    """One row of a table. ``errors`` holds per-frame arrays (pose deg, force N, torque N·m)."""

    key: str
    family: str
    label: str
    errors: dict[str, NDArray[np.float64]]
    fps: float | None = None
    fps_frames: int = 0
    unstable_fraction: float | None = None
    adapted_fraction: float | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"key": self.key, "family": self.family, "label": self.label,
                               "n_frames": int(self.errors["pose"].size), "fps": self.fps,
                               "fps_frames": self.fps_frames,
                               "unstable_fraction": self.unstable_fraction,
                               "adapted_fraction": self.adapted_fraction}
        for name in ERROR_NAMES:
            out[name] = summarize(self.errors[name]).to_dict()
        out.update(self.extra)
        return out


@dataclass
class TaskResult:
    task: str
    rows: list[MethodResult]
    state_rows: list[MethodResult]
    info: dict[str, Any]


def load_test_data(data: str, task: str, models: TaskModels, measure: MeasureSettings
                   ) -> TestData:
    """Features of the task's test frames, one demonstration at a time (images are not all
    held), the images of ``fps_frames`` evenly spaced frames for timing, the evaluation frames'
    index (``eval_frames`` evenly spaced, or all) and their 32x32 pixels (for the k-NN)."""


    with DemoDataset(data) as ds:
        sp = task_split(task).restrict(ds.keys())
        if not sp.test:
            raise EvaluationError(f"{data}: holds none of the test demonstrations of task {task}")
        counts = [ds.num_frames(k) for k in sp.test]
        total = int(sum(counts))
        timing = np.unique(np.linspace(0, total - 1, min(total, measure.fps_frames))
                           .astype(np.int64))
        ev = eval_index(total, measure.eval_frames)
        Vs, Ws, Es, imgs, pix = [], [], [], [], []
        start = 0
        for key, n in zip(sp.test, counts, strict=True):
            demo = ds.load(key, images=True)
            Vs.append(models.skill.features(demo.images))
            Ws.append(np.concatenate([demo.quat, demo.wrench], axis=1))
            Es.append(np.full(n, key[0] * 1000 + key[1], np.int64))
            local = timing[(timing >= start) & (timing < start + n)] - start
            imgs.append(demo.images[local])
            local_ev = ev[(ev >= start) & (ev < start + n)] - start
            pix.append(downsample32(demo.images[local_ev]))
            start += n
    return TestData(V=np.concatenate(Vs), W=canonical_w(np.concatenate(Ws)),
                    episode=np.concatenate(Es), timing_images=np.concatenate(imgs),
                    timing_index=timing, keys=list(sp.test), eval_index=ev,
                    eval_pixels=np.concatenate(pix))


def eval_index(total: int, frames: int | None) -> NDArray[np.int64]:
    """The evaluation frames: ``frames`` evenly spaced of ``total`` (all if None or more)."""
    if frames is None or total <= frames:
        return np.arange(total, dtype=np.int64)
    return np.unique(np.linspace(0, total - 1, frames).astype(np.int64))


def time_interleaved(steps: dict[str, tuple[Callable[[NDArray[np.uint8]], Any], int]],
                     images: NDArray[np.uint8], progress: bool = False, desc: str = "timing",
                     timing_threads: int | None = 1) -> dict[str, tuple[float, int]]:
    """FPS ``(1 / median seconds, frames timed)`` of each ``step(image)``, batch of one.

    Frame by frame, every method still under its frame count is timed on the same image, in
    turn, so a load spike on a shared machine hits all methods alike instead of one row. Each
    method gets 3 untimed warm-up calls first. Torch and numpy's BLAS run on
    ``timing_threads`` threads meanwhile (1: fastest for batch-one inference, as in the
    control loop).
    """
    import torch

    if images.shape[0] == 0 or not steps:
        return {}
    from threadpoolctl import threadpool_limits

    threads = torch.get_num_threads()
    if timing_threads is None:
        return _time_all(steps, images, progress, desc)
    torch.set_num_threads(timing_threads)
    try:
        # numpy's BLAS too: a multi-threaded GEMM at batch one waits on a descheduled peer
        # thread on a loaded machine (seen as 5-10x slower, erratic rows).
        with threadpool_limits(limits=timing_threads, user_api="blas"):
            return _time_all(steps, images, progress, desc)
    finally:
        torch.set_num_threads(threads)


def _time_all(steps: dict[str, tuple[Callable[[NDArray[np.uint8]], Any], int]],
              images: NDArray[np.uint8], progress: bool, desc: str
              ) -> dict[str, tuple[float, int]]:
    from tqdm import tqdm

    for step, _ in steps.values():
        for i in range(min(3, images.shape[0])):
            step(images[i])
    counts = {k: min(f, images.shape[0]) for k, (_, f) in steps.items()}
    times: dict[str, list[float]] = {k: [] for k in steps}
    for i in tqdm(range(max(counts.values())), desc=desc, disable=not progress, leave=False):
        for k, (step, _) in steps.items():
            if i < counts[k]:
                t0 = time.perf_counter()
                step(images[i])
                times[k].append(time.perf_counter() - t0)
    return {k: (fps_from_seconds(v), len(v)) for k, v in times.items()}


def mc_predict_batched(models: TaskModels, V: NDArray[np.float64], n: int,
                       rng: np.random.Generator) -> NDArray[np.float64]:
    """The MC baseline's best-of-``n`` prediction for every row of ``V`` (features), in chunks
    of at most ``MC_CHUNK_ELEMENTS`` row-candidate pairs."""
    mc = models.skill.mc
    if mc is None:
        raise EvaluationError("the task's skill model has no MC baseline")
    rows = max(1, MC_CHUNK_ELEMENTS // n)
    out = np.empty((V.shape[0], 10))
    for s in range(0, V.shape[0], rows):
        out[s:s + rows] = mc.predict(V[s:s + rows], n, rng)[0]
    return out


def evaluate_task(data: str, task: str, models: TaskModels, measure: MeasureSettings,
                  progress: bool = True) -> TaskResult:
    """All rows of one task (see the module docstring)."""
    from tqdm import tqdm

    t_start = time.perf_counter()
    test = load_test_data(data, task, models, measure)
    enc, pol = models.skill.encoder, models.skill.policy
    imgs = test.timing_images
    ev = test.eval_index
    Ve, We = test.V[ev], test.W[ev]
    n_steps = 2 + len(measure.mc_samples) + len(measure.sigmas) * len(measure.readings) \
        + (1 if models.state_policy is not None and measure.state_variant else 0) \
        + (1 if measure.knn else 0)
    bar = tqdm(total=n_steps, desc=f"{task}: methods", disable=not progress, leave=False)
    rows: list[MethodResult] = []
    stage_s: dict[str, float] = {}

    mean_w = canonical_w(pol.mean_[pol.in_dim_:][None])
    rows.append(MethodResult("mean", "baseline", "training mean",
                             frame_errors(np.repeat(mean_w, Ve.shape[0], 0), We)))
    bar.update(1)

    if measure.knn:
        bar.set_postfix(method="k-NN references")
        t = time.perf_counter()
        tx, tw = load_train_pixels(data, task)
        rows.append(MethodResult("knn_pixels", "reference",
                                 f"k-NN (k={measure.knn_k}) on 32x32 pixels",
                                 frame_errors(knn_predict(tx, tw, test.eval_pixels,
                                                          measure.knn_k), We)))
        del tx
        if models.nodes_w.shape[0] == models.train_frames:  # every training node is cached
            sd = np.where(models.nodes_v.std(0) > 1e-9, models.nodes_v.std(0), 1.0)
            mu = models.nodes_v.mean(0)
            rows.append(MethodResult(
                "knn_features", "reference", f"k-NN (k={measure.knn_k}) on the 40-D features",
                frame_errors(knn_predict((models.nodes_v - mu) / sd, models.nodes_w,
                                         (Ve - mu) / sd, measure.knn_k), We)))
        stage_s["knn"] = time.perf_counter() - t
        bar.update(1)

    # MC: errors batched over the evaluation frames (timing below, with every other method).
    t = time.perf_counter()
    mc = models.skill.mc
    steps: dict[str, tuple[Callable[[NDArray[np.uint8]], Any], int]] = {}
    for n in measure.mc_samples:
        bar.set_postfix(method=f"MC {n}")
        w = mc_predict_batched(models, Ve, n, np.random.default_rng([measure.seed, n]))
        rows.append(MethodResult(f"mc_{n}", "MC", f"{n} samples", frame_errors(w, We)))
        rng_t = np.random.default_rng([measure.seed, n, 1])

        def mc_step(img: NDArray[np.uint8], n: int = n, rng_t: np.random.Generator = rng_t
                    ) -> Any:
            return mc.predict(enc.feature_one(img)[None], n, rng_t)

        steps[f"mc_{n}"] = (mc_step, measure.mc_fps_frames(n))
        bar.update(1)
    stage_s["mc"] = time.perf_counter() - t

    # GMM: one GMR for all rows (the regression does not depend on m or the reading).
    t = time.perf_counter()
    bar.set_postfix(method="GMR")
    base = pol.predict(Ve, None, measure.sigmas[0], measure.readings[0], adapt=False)
    rows.append(MethodResult("gmr", "GMR", "GMR, no adaptation",
                             frame_errors(base.w_gmr, We)))
    steps["gmr"] = (lambda img: pol.predict(enc.feature_one(img)[None], adapt=False),
                    measure.fps_frames)
    bar.update(1)
    for reading in measure.readings:
        for m in measure.sigmas:
            bar.set_postfix(method=f"GMM {m:g}σ {reading}")
            pred = pol.predict(Ve, None, m, reading, adapt=True)
            unstable = float(np.mean(~pred.stable))
            key = f"gmm_{m:g}sigma_{reading}"
            rows.append(MethodResult(key, f"GMM ({reading})", f"{m:g}-sigma region",
                                     frame_errors(pred.w, We), None, 0, unstable, unstable))

            def gmm_step(img: NDArray[np.uint8], m: float = m, reading: str = reading) -> Any:
                return pol.predict(enc.feature_one(img)[None], None, m, reading)

            steps[key] = (gmm_step, measure.fps_frames)
            bar.update(1)
    coverage = region_coverage(models, Ve, We, measure)
    stage_s["gmm"] = time.perf_counter() - t

    state_rows: list[MethodResult] = []
    if models.state_policy is not None and measure.state_variant:
        t = time.perf_counter()
        bar.set_postfix(method="state-conditioned")
        state_rows, state_step = _state_rows(models, test)
        if state_step is not None:
            steps["next_state_gmm"] = (state_step, measure.fps_frames)
        bar.update(1)
        stage_s["state"] = time.perf_counter() - t
    bar.close()
    t = time.perf_counter()
    fps = time_interleaved(steps, imgs, progress=progress, desc=f"{task}: timing",
                           timing_threads=measure.timing_threads)
    stage_s["timing"] = time.perf_counter() - t
    for r in rows + state_rows:
        k = "next_state_gmm" if r.key.startswith("next_state") else r.key
        if k in fps:
            r.fps, r.fps_frames = fps[k]
    info = {"task": task, "test_demos": [list(k) for k in test.keys],
            "test_frames": int(test.W.shape[0]), "eval_frames": int(ev.size),
            "timing_frames": int(imgs.shape[0]), "timing_threads": measure.timing_threads,
            "train_frames": models.train_frames,
            "train_seconds": models.train_seconds,
            "train_stage_seconds": models.train_stage_seconds, "models_reused": models.reused,
            "model_key": models.key, "evaluate_seconds": time.perf_counter() - t_start,
            "stage_seconds": stage_s,
            "policy_default": {"m_sigma": pol.m_sigma, "reading": pol.reading},
            "mc_objective": getattr(mc, "objective", None),
            "coverage": coverage,
            "encoder_feature_std_min": float(test.V.std(0).min()),
            "unstable_fraction_train": models.skill.metadata.get("training", {})
            .get("policy", {}).get("unstable_fraction_train")}
    return TaskResult(task, rows, state_rows, info)


def region_coverage(models: TaskModels, V: NDArray, W: NDArray, measure: MeasureSettings
                    ) -> dict[str, dict[str, dict[str, float]]]:
    """Per reading and m: the nominal mass, the measured fraction of held-out true nodes
    ``(v, w)`` and of (cached) training nodes inside some component's m-sigma region, and the
    fraction of GMR predictions ``(v, ŵ)`` judged stable (what the policy's test uses)."""
    pol = models.skill.policy
    gmr = pol.predict(V, adapt=False).w_gmr
    out: dict[str, dict[str, dict[str, float]]] = {}
    for reading in measure.readings:
        out[reading] = {}
        for m in measure.sigmas:
            held = pol.evaluate(V, W, None, m, reading)[0]
            train = pol.evaluate(models.nodes_v, models.nodes_w, None, m, reading)[0]
            at_hat = pol.evaluate(V, gmr, None, m, reading)[0]
            out[reading][f"{m:g}"] = {
                "nominal": float(erf(m / np.sqrt(2.0))) if reading == "mass" else float("nan"),
                "held_out_true": float(held.mean()), "train_true": float(train.mean()),
                "at_gmr_prediction": float(at_hat.mean())}
    return out


def _state_rows(models: TaskModels, test: TestData
                ) -> tuple[list[MethodResult], Callable[[NDArray[np.uint8]], Any] | None]:
    """Next-step prediction ``w_{t+1}`` on consecutive test pairs (policy default m/reading)."""

    sp, pol, enc = models.state_policy, models.skill.policy, models.skill.encoder
    assert sp is not None
    Vt, Wt, Wn = make_transitions(test.V, test.W, test.episode)
    if Vt.shape[0] == 0:
        return [], None
    teacher = sp.predict(Vt, Wt)
    image_only = pol.predict(Vt)
    fr_t, fr_i = float(np.mean(~teacher.stable)), float(np.mean(~image_only.stable))
    rows = [MethodResult("next_hold", "next step", "hold w_t", frame_errors(Wt, Wn)),
            MethodResult("next_image_gmr", "next step", "image-only GMR ŵ(x_t), no adaptation",
                         frame_errors(image_only.w_gmr, Wn), unstable_fraction=fr_i,
                         adapted_fraction=0.0),
            MethodResult("next_image_gmm", "next step", "image-only GMM ŵ(x_t), adapted",
                         frame_errors(image_only.w, Wn), unstable_fraction=fr_i,
                         adapted_fraction=fr_i),
            MethodResult("next_state_gmr", "next step",
                         "state GMR ŵ(x_t, w_t), measured w_t, no adaptation",
                         frame_errors(teacher.w_gmr, Wn), unstable_fraction=fr_t,
                         adapted_fraction=0.0),
            MethodResult("next_state_gmm", "next step",
                         "state GMM ŵ(x_t, w_t), measured w_t, adapted",
                         frame_errors(teacher.w, Wn), unstable_fraction=fr_t,
                         adapted_fraction=fr_t)]
    # Rollout: each demonstration starts from its first measured w, then feeds back ŵ.
    ep = test.episode
    starts = np.r_[0, np.nonzero(ep[1:] != ep[:-1])[0] + 1]
    lengths = np.diff(np.r_[starts, ep.size])
    mask = np.ones(ep.size, bool)
    mask[starts] = False
    for adapt in (False, True):
        w_cur = test.W[starts].copy()
        pred_all = np.empty_like(test.W)
        pred_all[starts] = w_cur
        unstable = 0
        for t in range(1, int(lengths.max())):
            alive = lengths > t
            i = starts[alive] + t - 1
            p = sp.predict(test.V[i], w_cur[alive], adapt=adapt)
            w_cur[alive] = p.w
            pred_all[i + 1] = p.w
            unstable += int(np.sum(~p.stable))
        frac = unstable / max(int(mask.sum()), 1)
        rows.append(MethodResult(
            "next_state_rollout" if adapt else "next_state_rollout_gmr", "next step",
            "state GMM rollout ŵ(x_t, ŵ_t), adapted" if adapt
            else "state GMR rollout ŵ(x_t, ŵ_t), no adaptation",
            frame_errors(pred_all[mask], test.W[mask]), unstable_fraction=frac,
            adapted_fraction=frac if adapt else 0.0))
    w0 = test.W[test.timing_index[0]][None]
    return rows, lambda img: sp.predict(enc.feature_one(img)[None], w0)
