"""The examination benchmark end to end: the tiny preset (2 episodes) in this process and through
a local Dask cluster give identical results; bad names are one clear error."""

from __future__ import annotations

import importlib.util
import json

import numpy as np
import pytest

from drake_us.cli import main as cli_main
from drake_us.examination.benchmark import (
    BenchmarkError,
    aggregate_results,
    episode_seed,
    format_results,
    make_plan,
    run_benchmark,
    strip_timing,
)


@pytest.fixture(scope="module")
def tiny_plan():
    return make_plan("tiny")


@pytest.fixture(scope="module")
def tiny_results(tiny_plan):
    return run_benchmark(tiny_plan, workers=1)


def test_tiny_plan_is_two_policies_on_one_placement(tiny_plan):
    eps = tiny_plan.episodes
    assert [e.policy for e in eps] == ["hold", "expert"]
    assert {e.key[:2] for e in eps} == {(13, 1)}
    # same (volunteer, case): same placement and the same seed for every policy
    assert eps[0].placement == eps[1].placement and not eps[0].placement.is_nominal
    assert eps[0].seed == eps[1].seed == episode_seed(0, 13, 1) != episode_seed(1, 13, 1)


def test_tiny_preset_end_to_end(tiny_results):
    assert len(tiny_results) == 2
    hold, expert = tiny_results
    for r in tiny_results:
        assert r["finished"] and r["faults"] == 0
        assert r["n_scan_frames"] == pytest.approx(15, abs=1)  # 1.5 s at 10 Hz
        assert 0.0 <= r["coverage"] <= 1.0
        assert r["max_force_N"] < r["force_limit_N"]
        assert np.isfinite(r["force_rmse_N"]) and r["force_rmse_N"] < 2.0
        tr = r["trace"]
        assert tr["best_image"].shape == (224, 224) and tr["best_image"].dtype == np.uint8
        assert len(tr["angle_deg"]) == r["n_scan_frames"]
    # hold-still keeps its start orientation; the expert moves the probe
    assert hold["trace"]["angle_deg"].max() < 1.0
    assert expert["trace"]["angle_deg"].max() > hold["trace"]["angle_deg"].max()
    rows = aggregate_results(tiny_results, ["hold", "expert"])
    assert [r["policy"] for r in rows["all"]] == ["hold", "expert"]
    table = format_results(rows)
    assert table.count("\n| hold |") + table.count("| hold |") >= 1 and "expert" in table


@pytest.mark.skipif(importlib.util.find_spec("distributed") is None,
                    reason="Dask distributed not installed (the 'cluster' extra): "
                           "pip install 'drake_us[cluster]'")
def test_local_dask_gives_identical_results(tiny_plan, tiny_results):
    dask = run_benchmark(tiny_plan, workers=2, address="local-dask")
    for a, b in zip(tiny_results, dask):
        assert json.dumps(strip_timing(a), sort_keys=True, default=str) == \
            json.dumps(strip_timing(b), sort_keys=True, default=str)
        for k in a["trace"]:
            np.testing.assert_array_equal(a["trace"][k], b["trace"][k])


def test_bad_names_are_one_clear_error(tmp_path, capsys):
    with pytest.raises(BenchmarkError, match="--preset 'huge': choose from tiny, quick, full"):
        make_plan("huge")
    with pytest.raises(BenchmarkError, match="unknown policy 'dance'"):
        make_plan("tiny", policies=["hold", "dance"])
    assert cli_main(["examine", "--preset", "nope", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "--preset 'nope'" in err
    assert cli_main(["examine", "--preset", "tiny", "--policies", "hold,robot",
                     "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "unknown policy 'robot'" in err
    assert not (tmp_path / "o").exists()  # nothing written


def test_named_models_sit_side_by_side_in_one_plan(tmp_path):
    """``skill:NAME`` runs ``models[NAME]``; plain ``skill`` the --model one; the same episodes
    (placement, seed) for every policy; a named policy without its model is refused."""
    from drake_us.examination.benchmark import base_policy, scan_options

    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir()
    b.mkdir()
    plan = make_plan("tiny", policies=["hold", "skill", "skill:new"], model_dir=a,
                     models={"new": b})
    eps = {e.policy: e for e in plan.episodes}
    assert list(eps) == ["hold", "skill", "skill:new"]
    assert eps["skill"].model_dir == str(a) and eps["skill:new"].model_dir == str(b)
    assert eps["hold"].model_dir == str(a)
    assert len({(e.placement, e.seed) for e in plan.episodes}) == 1
    assert base_policy("skill:new") == "skill" and scan_options(eps["skill:new"]).policy == \
        "skill"
    with pytest.raises(BenchmarkError, match="skill:NAME needs --models"):
        make_plan("tiny", policies=["skill:new"])
    with pytest.raises(BenchmarkError, match="unknown policy 'expert:new'"):
        make_plan("tiny", policies=["expert:new"], models={"new": b})
    with pytest.raises(BenchmarkError, match="no such model directory"):
        make_plan("tiny", policies=["skill:x"], models={"x": tmp_path / "missing"})
    with pytest.raises(SystemExit):  # argparse: not NAME=DIR
        cli_main(["examine", "--preset", "tiny", "--policies", "skill:new", "--models", "new",
                  "--out", str(tmp_path / "o")])


def test_outputs_from_the_tiny_results(tiny_plan, tiny_results, tmp_path):
    from drake_us.examination.benchmark import results_document, write_json
    from drake_us.examination.pictures import draw_pictures, save_traces

    doc = results_document(tiny_plan, tiny_results, command="drake-us examine --preset tiny",
                           wall_time_s=10.0, workers=1, address=None)
    write_json(tmp_path / "results.json", doc)
    back = json.loads((tmp_path / "results.json").read_text())
    assert back["command"].endswith("--preset tiny") and back["machine"]["cpus"] >= 1
    assert len(back["episodes"]) == 2 and "trace" not in back["episodes"][0]
    assert back["aggregate"]["all"][1]["policy"] == "expert"
    with np.load(save_traces(tmp_path / "traces.npz", tiny_results), allow_pickle=False) as z:
        assert "v13_c1_expert/best_image" in z.files
    for p in draw_pictures(tmp_path, tiny_results):
        assert p.stat().st_size > 5000, p


def test_named_model_policies_get_their_own_colours():
    from drake_us.examination.pictures import COLOURS, policy_colours

    pols = ["hold", "skill", "skill:a", "skill:b", "expert"]
    cols = policy_colours(pols)
    assert len(set(cols.values())) == len(pols)
    assert cols["skill"] == COLOURS["skill"] and cols["skill:a"] not in COLOURS.values()


def test_set_overrides_reach_every_episode_and_bad_ones_are_refused(tmp_path):
    plan = make_plan("tiny", overrides=["controller.supervisor.max_tilt_deg=40"])
    assert all(e.overrides[-1] == "controller.supervisor.max_tilt_deg=40" for e in plan.episodes)
    with pytest.raises(BenchmarkError, match="--set 'tilt': expected KEY=VALUE"):
        make_plan("tiny", overrides=["tilt"])
