"""Unit tests of the evaluation harness: metrics, settings, cache key, timing, MC batching,
report writing and the paper-expectation checks (no data set, no training of an MAE)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from drake_us.evaluation.harness import (
    MethodResult,
    TaskResult,
    mc_predict_batched,
    time_interleaved,
)
from drake_us.evaluation.metrics import MetricError, fps_from_seconds, frame_errors, summarize
from drake_us.evaluation.models import cache_key
from drake_us.evaluation.report import checks, pooled_rows, write_summary, write_task
from drake_us.evaluation.settings import (
    MeasureSettings,
    SettingsError,
    TrainSettings,
    quick_settings,
    with_overrides,
)
from drake_us.geometry import quat_from_axis_angle


def _w(q, f=(0, 0, 10), t=(0, 0, 0)):
    return np.concatenate([np.asarray(q, float), f, t])[None]


def test_pose_error_is_geodesic_and_sign_invariant():
    q0 = np.array([1.0, 0, 0, 0])
    q30 = quat_from_axis_angle([1.0, 0, 0], np.radians(30.0))
    e = frame_errors(_w(q30), _w(q0))
    assert e["pose"][0] == pytest.approx(30.0, abs=1e-9)
    assert frame_errors(_w(-q30), _w(q30))["pose"][0] == pytest.approx(0.0, abs=1e-6)
    # 170 degrees one way is 170, not 190 or 10.
    q170 = quat_from_axis_angle([0, 0, 1.0], np.radians(170.0))
    assert frame_errors(_w(q170), _w(q0))["pose"][0] == pytest.approx(170.0, abs=1e-6)


def test_force_and_torque_errors_are_euclidean_norms():
    q = [1.0, 0, 0, 0]
    e = frame_errors(_w(q, (3, 4, 10), (0.1, 0, 0)), _w(q, (0, 0, 10), (0, 0.2, 0.2)))
    assert e["force"][0] == pytest.approx(5.0)
    assert e["torque"][0] == pytest.approx(np.sqrt(0.01 + 0.04 + 0.04))


def test_metric_errors_name_the_problem():
    good = _w([1.0, 0, 0, 0])
    with pytest.raises(MetricError, match=r"predicted w.*\[N, 10\]"):
        frame_errors(np.zeros((1, 7)), good)
    with pytest.raises(MetricError, match="true w: non-finite value in row 1"):
        frame_errors(np.repeat(good, 2, 0), np.r_[good, np.full((1, 10), np.nan)])
    with pytest.raises(MetricError, match="2 rows"):
        frame_errors(np.repeat(good, 2, 0), good)
    with pytest.raises(MetricError):
        fps_from_seconds([])
    with pytest.raises(MetricError):
        summarize([])


def test_summary_and_fps():
    s = summarize([1.0, 2.0, 3.0, 6.0])
    assert (s.mean, s.median, s.n) == (3.0, 2.5, 4)
    assert s.std == pytest.approx(np.std([1, 2, 3, 6]))
    assert s.fmt(1) == "3.0 ± 1.9"
    assert fps_from_seconds([0.01, 0.02, 1.0]) == pytest.approx(50.0)


def test_settings_validation_and_overrides():
    with pytest.raises(SettingsError, match="mc_samples"):
        MeasureSettings(mc_samples=(0,))
    with pytest.raises(SettingsError, match="readings"):
        MeasureSettings(readings=("loose",))
    with pytest.raises(SettingsError, match="tsne_iter"):
        MeasureSettings(tsne_iter=10)
    with pytest.raises(SettingsError, match="components"):
        TrainSettings(components=0)
    m = MeasureSettings(fps_frames=200, mc_fps_budget=200_000, mc_fps_min_frames=10)
    assert [m.mc_fps_frames(n) for n in (50, 1000, 10000, 100000)] == [200, 200, 20, 10]
    t, m2 = with_overrides(TrainSettings(), m, components=8, fps_frames=None, sigmas=(2.0,))
    assert t.components == 8 and m2.fps_frames == 200 and m2.sigmas == (2.0,)
    with pytest.raises(SettingsError, match="unknown settings"):
        with_overrides(t, m, colour="red")


def test_cache_key_depends_on_everything_that_decides_the_models():
    t = TrainSettings()
    keys = [(1, 1), (1, 2)]
    k0, desc = cache_key("gen:abc", "intra-patient", keys, t, True)
    assert cache_key("gen:abc", "intra-patient", keys, t, True)[0] == k0
    others = [cache_key("gen:abd", "intra-patient", keys, t, True),
              cache_key("gen:abc", "inter-bmi", keys, t, True),
              cache_key("gen:abc", "intra-patient", keys[:1], t, True),
              cache_key("gen:abc", "intra-patient", keys, TrainSettings(components=12), True),
              cache_key("gen:abc", "intra-patient", keys, quick_settings()[0], True),
              cache_key("gen:abc", "intra-patient", keys, t, False)]
    assert len({k for k, _ in others} | {k0}) == len(others) + 1
    assert desc["train"]["components"] == 16 and len(desc["skills_code"]) == 16


def test_time_interleaved_counts_frames_per_method_and_restores_threads():
    import torch

    calls = {"a": 0, "b": 0}

    def step(key):
        def f(img):
            calls[key] += 1
            return float(img.sum())
        return f

    images = np.zeros((12, 224, 224), np.uint8)
    before = torch.get_num_threads()
    out = time_interleaved({"a": (step("a"), 12), "b": (step("b"), 4)}, images,
                           timing_threads=1)
    assert torch.get_num_threads() == before
    assert out["a"][1] == 12 and out["b"][1] == 4
    assert calls == {"a": 12 + 3, "b": 4 + 3}  # 3 warm-up calls each
    assert all(fps > 0 for fps, _ in out.values())


def test_mc_batched_equals_one_big_call():
    from drake_us.evaluation.models import TaskModels
    from drake_us.skills.mc import McBaseline

    rng = np.random.default_rng(0)
    V = rng.normal(size=(300, 40))
    q = np.c_[np.ones(300), 0.1 * rng.normal(size=(300, 3))]
    W = np.c_[q / np.linalg.norm(q, axis=1, keepdims=True), rng.normal(size=(300, 6))]
    mc = McBaseline(hidden=(16,), epochs=2, seed=0).fit(V, W)

    class _Skill:
        pass

    skill = _Skill()
    skill.mc = mc
    models = TaskModels(skill, None, V, W, "k", False, 0.0, 300)  # type: ignore[arg-type]
    a = mc_predict_batched(models, V[:150], 400, np.random.default_rng(5))  # 50 rows per chunk
    b = mc.predict(V[:150], 400, np.random.default_rng(5))[0]
    np.testing.assert_array_equal(a, b)


def _fake_task(task: str, rng: np.random.Generator, gmm_scale: float, n: int = 200
               ) -> TaskResult:
    def errs(scale):
        return {"pose": scale * rng.gamma(2.0, 5.0, n), "force": scale * rng.gamma(2.0, 1.0, n),
                "torque": scale * rng.gamma(2.0, 0.05, n)}

    rows = [MethodResult(f"mc_{N}", "MC", f"{N} samples", errs(1.0), fps=5000.0 / N,
                         fps_frames=10) for N in (50, 500, 5000)]
    rows += [MethodResult(f"gmm_{m}sigma_mass", "GMM (mass)", f"{m}-sigma region",
                          errs(gmm_scale), 300.0, 20, 0.1 * m, 0.1 * m) for m in (1, 2, 3)]
    rows.append(MethodResult("knn_pixels", "reference", "k-NN (k=10) on 32x32 pixels",
                             errs(0.6)))
    rows.append(MethodResult("mean", "baseline", "training mean", errs(1.5)))
    state = [MethodResult("next_hold", "next step", "hold w_t", errs(0.1))]
    info = {"task": task, "test_demos": [[1, 5]], "test_frames": 2 * n, "eval_frames": n,
            "coverage": {"mass": {"3": {"nominal": 0.9973, "held_out_true": 0.8,
                                        "train_true": 0.99, "at_gmr_prediction": 0.97}}},
            "timing_frames": 20, "train_frames": 800, "train_seconds": 1.0,
            "models_reused": False, "model_key": "k", "evaluate_seconds": 1.0,
            "unstable_fraction_train": {"mass": {"3": 0.01}}}
    return TaskResult(task, rows, state, info)


def test_checks_compare_like_with_like_paired():
    rng = np.random.default_rng(1)
    better = _fake_task("intra-patient", rng, 0.3)
    worse = _fake_task("inter-bmi", rng, 3.0)
    c = checks([better, worse])
    for m in (1, 2, 3):
        row = c["intra-patient"]["rows"][f"gmm_{m}sigma_mass"]
        for e in ("pose", "force", "torque"):
            x = row[e]
            assert x["verdict"] == "better" and x["diff"] < 0 and x["p"] < 1e-6
            mc_means = {r.key: float(r.errors[e].mean()) for r in better.rows
                        if r.family == "MC"}
            assert x["best_mc"] == min(mc_means, key=mc_means.get)
            assert x["at_or_below_knn_pixels"]  # 0.3 x vs 0.6 x
        assert c["inter-bmi"]["rows"][f"gmm_{m}sigma_mass"]["pose"]["verdict"] == "worse"
        assert not c["inter-bmi"]["rows"][f"gmm_{m}sigma_mass"]["pose"][
            "at_or_below_knn_pixels"]
    assert c["intra-patient"]["mc_fps_loglog_slope"] == pytest.approx(-1.0)
    assert c["intra-patient"]["gmm_fps_min"] == 300.0
    # MC rows drawn from one distribution: larger N is no different (a tie, not a verdict).
    assert set(c["intra-patient"]["mc_largest_vs_smallest_n"]) == {"pose", "force", "torque"}


def test_paired_compare_sees_a_small_consistent_shift_and_no_shift():
    from drake_us.evaluation.report import _verdict, paired_compare

    rng = np.random.default_rng(0)
    a = rng.gamma(2.0, 5.0, 500)
    c = paired_compare(a - 0.2, a + rng.normal(0, 0.05, 500))
    assert _verdict(c) == "better" and c["ci_high"] < 0
    c = paired_compare(a, a + rng.normal(0, 1.0, 500))
    assert _verdict(c) == "tie" and c["ci_low"] < 0 < c["ci_high"]
    assert paired_compare(a, a)["p"] == 1.0


def test_knn_reference_and_downsampling():
    from drake_us.evaluation.reference import downsample32, knn_predict, paper_ratios

    img = np.zeros((2, 224, 224), np.uint8)
    img[0, :7, :7] = 70
    img[1, 7:14, :] = 255
    x = downsample32(img)
    assert x.shape == (2, 1024) and x[0, 0] == pytest.approx(70.0) and x[0, 1] == 0
    assert np.all(x[1, 32:64] == 255) and x[1].sum() == pytest.approx(255 * 32)
    with pytest.raises(ValueError, match="224"):
        downsample32(np.zeros((1, 100, 100), np.uint8))
    rng = np.random.default_rng(0)
    tx = rng.normal(size=(50, 3))
    q = np.c_[np.ones(50), 0.05 * rng.normal(size=(50, 3))]
    tw = np.c_[q / np.linalg.norm(q, axis=1, keepdims=True), rng.normal(size=(50, 6))]
    pred = knn_predict(tx, tw, tx[:5] + 1e-6, k=1)
    np.testing.assert_allclose(pred, tw[:5], atol=1e-9)
    pred3 = knn_predict(tx, tw, tx[:1], k=3)
    d = np.linalg.norm(tx - tx[0], axis=1)
    near = np.argsort(d)[:3]
    np.testing.assert_allclose(pred3[0, 4:], tw[near, 4:].mean(0))
    assert np.linalg.norm(pred3[0, :4]) == pytest.approx(1.0)
    r = paper_ratios("Table I (summary of five tasks)")
    assert r["pose"] == pytest.approx(20.61 / 23.63) and r["pose_best_mc_n"] == 5000
    assert r["force"] == pytest.approx(1.21 / 1.87)


def test_default_model_cache_stays_out_of_docs(tmp_path):
    from pathlib import Path

    from drake_us.cli.evaluate import DEFAULT_OUT, DOCS_MODELS, default_models_dir

    assert default_models_dir(tmp_path / "docs" / "results") == DOCS_MODELS
    assert default_models_dir(tmp_path / "out") == tmp_path / "out" / "models"
    assert "docs" not in DEFAULT_OUT.parts and DEFAULT_OUT == Path("runs/evaluate")


def test_pooled_rows_concatenate_frames_and_weight_fractions():
    rng = np.random.default_rng(2)
    a, b = _fake_task("intra-patient", rng, 0.5, n=100), _fake_task("inter-age", rng, 0.5, n=300)
    b.rows[3].unstable_fraction = 0.5  # gmm 1 sigma: a has 0.1
    pooled = {r.key: r for r in pooled_rows([a, b])}
    g = pooled["gmm_1sigma_mass"]
    assert g.errors["pose"].size == 400
    assert g.unstable_fraction == pytest.approx((0.1 * 100 + 0.5 * 300) / 400)
    assert pooled["mean"].fps is None and pooled["mc_50"].fps == pytest.approx(100.0)


def test_writers_produce_tables_csv_json_and_pictures(tmp_path):
    rng = np.random.default_rng(3)
    tasks = [_fake_task("intra-patient", rng, 0.5), _fake_task("inter-gender", rng, 0.5)]
    for t in tasks:
        write_task(tmp_path / t.task, t, {"command": "test"})
        for f in ("table.md", "results.csv", "results.json", "errors.npz", "boxplots.png"):
            assert (tmp_path / t.task / f).stat().st_size > 0
    md = (tmp_path / "intra-patient" / "table.md").read_text()
    assert "| MC | 50 samples |" in md and "| GMM (mass) | 1-sigma region |" in md
    assert "Unstable (adapted)" in md and "10.0 %" in md
    text = write_summary(tmp_path, tasks, {"command": "test"})
    assert "All tasks" in text and "Like with like" in text and "Beside the paper" in text
    assert "measured coverage" in md and "99.73 %" in md and "80.0 %" in md
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["tasks"] == ["intra-patient", "inter-gender"]
    assert summary["pooled"][0]["n_frames"] == 400
    lines = (tmp_path / "summary.csv").read_text().splitlines()
    assert lines[0].startswith("task,key,family")
    assert sum(line.startswith("all,") for line in lines) == 9  # 8 rows + 1 state row
    with np.load(tmp_path / "intra-patient" / "errors.npz", allow_pickle=False) as z:
        assert z["mc_50__pose"].shape == (200,)


def test_region_coverage_of_a_gaussian_meets_the_nominal_mass():
    """One Gaussian component fitted to Gaussian nodes: the mass reading's measured coverage of
    held-out true nodes is its nominal level, the literal reading covers almost nothing in 50-D,
    and the test at the GMR prediction is more lenient than at the true node."""
    from drake_us.evaluation.harness import region_coverage
    from drake_us.evaluation.models import TaskModels
    from drake_us.skills.policy import GmmSkillPolicy

    rng = np.random.default_rng(0)
    mix = np.eye(50) + 0.3 * rng.normal(size=(50, 50)) / 7  # correlated components

    def nodes(n):
        z = rng.normal(size=(n, 50)) @ mix
        q = np.c_[np.ones(n), 0.01 * z[:, 40:43]]  # a near-identity rotation: nearly linear
        return z[:, :40], np.c_[q / np.linalg.norm(q, axis=1, keepdims=True), z[:, 43:49]]

    V, W = nodes(8000)
    Vh, Wh = nodes(3000)
    pol = GmmSkillPolicy(n_components=1, n_init=1, reg_covar=1e-6, seed=0).fit(V, W)

    class _Skill:
        policy = pol

    models = TaskModels(_Skill(), None, V, W, "k", False, 0.0, len(V))  # type: ignore[arg-type]
    cov = region_coverage(models, Vh, Wh, MeasureSettings(sigmas=(1.0, 2.0, 3.0)))
    for m, nominal, tol in (("1", 0.6827, 0.03), ("2", 0.9545, 0.02), ("3", 0.9973, 0.006)):
        c = cov["mass"][m]
        assert c["nominal"] == pytest.approx(nominal, abs=1e-4)
        assert c["held_out_true"] == pytest.approx(nominal, abs=tol), (m, c)
        assert c["train_true"] == pytest.approx(nominal, abs=tol), (m, c)
        assert c["at_gmr_prediction"] >= c["held_out_true"]
        assert cov["literal"][m]["held_out_true"] < 0.01
        assert np.isnan(cov["literal"][m]["nominal"])
    # ŵ is the conditional mean: tested there, the 1-sigma region holds far more than 68 %.
    assert cov["mass"]["1"]["at_gmr_prediction"] > cov["mass"]["1"]["held_out_true"] + 0.1
