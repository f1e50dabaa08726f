"""End to end: ``drake-us evaluate --quick`` on the small generated set (two of the five tasks,
to fit the CI budget; ``--tasks all`` is the same code five times), then a cached re-run."""

from __future__ import annotations

import json

import numpy as np
import pytest

from drake_us.cli import main
from drake_us.demos.splits import task_split
from drake_us.evaluation.run import QUICK_VOLUNTEERS

TASKS = ("intra-patient", "inter-bmi")
PER_TASK = ("table.md", "results.csv", "results.json", "errors.npz", "boxplots.png", "tsne.png")


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("eval") / "out"
    rc = main(["evaluate", "--quick", "--tasks", ",".join(TASKS), "--out", str(out),
               "--no-progress"])
    assert rc == 0
    return out


def _rows(out, task):
    return json.loads((out / task / "results.json").read_text())


def test_quick_outputs_exist(quick_run):
    out = quick_run
    for task in TASKS:
        for f in PER_TASK:
            assert (out / task / f).stat().st_size > 0, f"{task}/{f}"
    for f in ("summary.md", "summary.csv", "summary.json", "boxplots.png", "run.json"):
        assert (out / f).stat().st_size > 0
    assert (out / "quick.h5").is_file()
    assert "| MC | 50 samples |" in (out / "intra-patient" / "table.md").read_text()


def test_quick_numbers_are_sane(quick_run):
    for task in TASKS:
        res = _rows(quick_run, task)
        rows = {r["key"]: r for r in res["rows"]}
        assert {"mc_50", "mc_200", "mc_1000", "gmr", "mean"} <= set(rows)
        gmm = [r for r in res["rows"] if r["family"].startswith("GMM")]
        assert len(gmm) == 6
        for r in res["rows"] + res["state_rows"]:
            for e in ("pose", "force", "torque"):
                assert np.isfinite(r[e]["mean"]) and r[e]["mean"] >= 0, (task, r["key"], e)
            assert 0.0 <= r["pose"]["mean"] <= 180.0
            for f in ("unstable_fraction", "adapted_fraction"):
                assert r[f] is None or 0.0 <= r[f] <= 1.0
            if r["family"] not in ("baseline", "reference") and not r["key"].startswith(
                    ("next_hold", "next_image")):
                assert r["fps"] is not None and r["fps"] > 0, r["key"]
        for reading in ("mass", "literal"):
            fr = [rows[f"gmm_{m}sigma_{reading}"]["unstable_fraction"] for m in (1, 2, 3)]
            assert fr[0] >= fr[1] >= fr[2], (reading, fr)  # a wider region judges fewer
        for m in (1, 2, 3):  # in 50-D the literal radius m is inside the mass radius
            assert (rows[f"gmm_{m}sigma_literal"]["unstable_fraction"]
                    >= rows[f"gmm_{m}sigma_mass"]["unstable_fraction"])
        # MC timing frames bounded for large N, never more than for small N.
        assert rows["mc_1000"]["fps_frames"] <= rows["mc_50"]["fps_frames"]
        assert {r["key"] for r in res["state_rows"]} == {
            "next_hold", "next_image_gmr", "next_image_gmm", "next_state_gmr", "next_state_gmm",
            "next_state_rollout_gmr", "next_state_rollout"}
        # Every main row on the same frames; the k-NN references among them.
        assert {r["n_frames"] for r in res["rows"]} == {res["info"]["eval_frames"]}
        assert {"knn_pixels", "knn_features"} <= set(rows)
        cov = res["info"]["coverage"]["mass"]
        assert [round(cov[m]["nominal"], 4) for m in ("1", "2", "3")] == [0.6827, 0.9545,
                                                                           0.9973]
        assert all(0.0 <= cov[m]["held_out_true"] <= 1.0 for m in cov)
        assert res["checks"]["rows"]["gmm_3sigma_mass"]["pose"]["verdict"] in (
            "better", "worse", "tie")


def test_test_frames_never_trained_on(quick_run):
    for task in TASKS:
        res = _rows(quick_run, task)
        meta = json.loads((quick_run / "models" / task / "skill" / "metadata.json").read_text())
        train = {tuple(k) for k in meta["train_demos"]}
        test = {tuple(k) for k in res["info"]["test_demos"]}
        assert train and test and not train & test
        sp = task_split(task)
        assert test == {k for k in sp.test if k[0] in QUICK_VOLUNTEERS}
        assert meta["training"]["n_frames"] == res["info"]["train_frames"]


def test_summary_pools_the_tasks(quick_run):
    s = json.loads((quick_run / "summary.json").read_text())
    assert s["tasks"] == list(TASKS)
    n = sum(_rows(quick_run, t)["info"]["test_frames"] for t in TASKS)
    pooled = {r["key"]: r for r in s["pooled"]}
    assert pooled["gmr"]["n_frames"] == n
    assert set(s["checks"]) == set(TASKS)


def test_cached_models_are_reused_and_give_the_same_errors(quick_run):
    before = _rows(quick_run, "inter-bmi")
    rc = main(["evaluate", "--quick", "--tasks", "inter-bmi", "--out", str(quick_run),
               "--tsne-nodes", "0", "--no-progress"])
    assert rc == 0
    after = _rows(quick_run, "inter-bmi")
    assert after["info"]["models_reused"] and not before["info"]["models_reused"]
    assert after["info"]["model_key"] == before["info"]["model_key"]
    # Every training stage timed, within the total, and carried over by the cache.
    st = before["info"]["train_stage_seconds"]
    assert set(st) == {"load", "mae", "features", "gmm", "mc", "state_gmm"}
    assert all(v >= 0 for v in st.values())
    assert sum(st.values()) <= before["info"]["train_seconds"] * 1.001
    assert after["info"]["train_stage_seconds"] == st
    assert {"knn", "mc", "gmm", "state", "timing", "tsne"} <= set(before["info"]["stage_seconds"])
    b = {r["key"]: r for r in before["rows"]}
    for r in after["rows"]:
        assert r["pose"]["mean"] == pytest.approx(b[r["key"]]["pose"]["mean"], rel=1e-9)
        assert r["force"]["mean"] == pytest.approx(b[r["key"]]["force"]["mean"], rel=1e-9)


def test_cli_errors_are_one_line(quick_run, tmp_path, capsys):
    assert main(["evaluate", "--data", str(tmp_path / "none.h5"), "--out", str(tmp_path)]) == 2
    assert "no such file" in capsys.readouterr().err
    assert main(["evaluate", "--out", str(tmp_path)]) == 2
    assert "--data is required" in capsys.readouterr().err
    data = str(quick_run / "quick.h5")
    assert main(["evaluate", "--data", data, "--out", str(tmp_path), "--tasks", "inter-foo"]) == 2
    err = capsys.readouterr().err
    assert "unknown task 'inter-foo'" in err and len(err.strip().splitlines()) == 1
    assert main(["evaluate", "--data", data, "--out", str(tmp_path), "--sigmas", "0"]) == 2
    assert "sigmas must be positive" in capsys.readouterr().err


def test_evaluate_without_out_writes_to_runs_evaluate_and_says_so(quick_run, tmp_path,
                                                                 monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    rc = main(["evaluate", "--quick", "--data", str(quick_run / "quick.h5"), "--models",
               str(quick_run / "models"), "--tasks", "inter-bmi", "--tsne-nodes", "0",
               "--no-progress"])
    assert rc == 0
    err = capsys.readouterr().err
    assert "outputs -> runs/evaluate" in err
    out = tmp_path / "runs" / "evaluate"
    assert (out / "inter-bmi" / "table.md").is_file() and (out / "summary.md").is_file()
    assert _rows(out, "inter-bmi")["info"]["models_reused"]  # the cache given by --models
    assert not (tmp_path / "docs").exists()


def test_a_run_stopped_part_way_leaves_the_summary_of_the_tasks_it_finished(
        quick_run, tmp_path, monkeypatch):
    import drake_us.evaluation.run as run_mod

    real = run_mod.evaluate_task

    def stop_at_inter_bmi(data, task, *a, **kw):
        if task == "inter-bmi":
            raise KeyboardInterrupt  # what stopping a long run looks like
        return real(data, task, *a, **kw)

    monkeypatch.setattr(run_mod, "evaluate_task", stop_at_inter_bmi)
    out = tmp_path / "out"
    rc = main(["evaluate", "--quick", "--data", str(quick_run / "quick.h5"), "--models",
               str(quick_run / "models"), "--tasks", "intra-patient,inter-bmi", "--out",
               str(out), "--tsne-nodes", "0", "--no-progress"])
    assert rc == 130  # the CLI's answer to an interrupt
    run = json.loads((out / "run.json").read_text())
    assert run["tasks"] == ["intra-patient", "inter-bmi"]
    assert run["tasks_done"] == ["intra-patient"]
    assert json.loads((out / "summary.json").read_text())["tasks"] == ["intra-patient"]
    assert not (out / "inter-bmi").exists()
