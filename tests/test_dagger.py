"""DAgger with the expert in the Drake loop: the labels (the rotation from the measured pose to
the expert's orientation H later, its force then), the node aggregation and refit, the shadow
expert (it labels, it never drives), and ``drake-us dagger`` end to end on a tiny case."""

from __future__ import annotations

import json

import numpy as np
import pytest

from drake_us.geometry import (
    quat_from_axis_angle,
    quat_geodesic_deg,
    quat_multiply,
)
from drake_us.skills.dagger import (
    DaggerError,
    DaggerNodes,
    aggregate_nodes,
    expert_relative_targets,
    refit_policy,
)
from drake_us.skills.policy import GmmSkillPolicy


def _yaw(deg):
    return quat_from_axis_angle([0.0, 0.0, 1.0], np.radians(deg))


def test_labels_are_the_rotation_to_the_experts_plan_h_ticks_later():
    n, h = 12, 3
    qm = np.array([_yaw(2.0 * k) for k in range(n)])          # the learner turns 2°/tick
    qe = np.array([_yaw(10.0 + 5.0 * k) for k in range(n)])   # the expert's plan, 5°/tick
    f = np.linspace(5.0, 8.0, n)
    ep = np.r_[np.zeros(6, int), np.ones(6, int)]
    usable = np.ones(n, bool)
    usable[1] = False
    rows, W = expert_relative_targets(qm, qe, f, ep, h, usable)
    # same episode, both ends usable: t in {0, 2} of episode 0 (1 unusable; 3..5 cross over)
    # and {6, 7, 8} of episode 1
    assert rows.tolist() == [0, 2, 6, 7, 8]
    for r, w in zip(rows, W):
        # composing the label with the measured pose gives the expert's orientation at t + h
        assert quat_geodesic_deg(quat_multiply(qm[r], w[:4]), qe[r + h]) < 1e-9
        assert w[0] >= 0
        np.testing.assert_allclose(w[4:], [0, 0, f[r + h], 0, 0, 0])
    # the rotation is in the probe frame: a left change of reference leaves it unchanged
    L = quat_from_axis_angle([1.0, 0.3, 0.0], 0.7)
    _, W2 = expert_relative_targets(quat_multiply(L, qm), quat_multiply(L, qe), f, ep, h,
                                    usable)
    np.testing.assert_allclose(W2, W, atol=1e-12)
    # rotations beyond max_angle_deg are dropped: 10 + 5(t+3) - 2t = 25 + 3t deg
    rows_c, _ = expert_relative_targets(qm, qe, f, ep, h, usable, max_angle_deg=40.0)
    assert rows_c.tolist() == [0, 2]
    # non-finite ticks are never a node's end
    qe_bad = qe.copy()
    qe_bad[5] = np.nan
    assert 2 not in expert_relative_targets(qm, qe_bad, f, ep, h)[0]
    for bad in (dict(horizon=0), dict(horizon=1.5), dict(max_angle_deg=-1.0)):
        kw = {"horizon": h, **bad}
        with pytest.raises(DaggerError):
            expert_relative_targets(qm, qe, f, ep, **kw)
    with pytest.raises(DaggerError, match="N, 4"):
        expert_relative_targets(qm[:, :3], qe, f, ep, h)


def test_aggregation_keeps_every_dagger_node_and_thins_the_demonstrations():
    rng = np.random.default_rng(0)
    Vd, Wd = rng.normal(size=(1000, 3)), rng.normal(size=(1000, 10))
    Va, Wa = rng.normal(size=(100, 3)) + 5, rng.normal(size=(100, 10))
    V, W, is_d = aggregate_nodes(Vd, Wd, Va, Wa, dagger_fraction=0.25)
    assert is_d.sum() == 100 and (~is_d).sum() == 300
    np.testing.assert_array_equal(V[is_d], Va)
    V, W, is_d = aggregate_nodes(Vd, Wd, Va, Wa, max_nodes=500)
    assert is_d.sum() == 100 and (~is_d).sum() == 400 and V.shape == (500, 3)
    V, _, is_d = aggregate_nodes(Vd, Wd, Va[:0], Wa[:0], dagger_fraction=0.5)
    assert not is_d.any() and V.shape[0] == 1000
    with pytest.raises(DaggerError, match="dagger_fraction"):
        aggregate_nodes(Vd, Wd, Va, Wa, dagger_fraction=1.0)
    with pytest.raises(DaggerError, match="like the demonstrations"):
        aggregate_nodes(Vd, Wd, Va[:, :2], Wa)


def test_refit_moves_the_prediction_to_the_experts_label_where_the_learner_went():
    """Demonstrations never visit v ~ +3; DAgger nodes there say 'turn +30° about the beam'.
    The refitted policy predicts that there and still the demonstrations' turn elsewhere."""
    rng = np.random.default_rng(1)
    Vd = rng.normal(0, 0.5, size=(600, 2))
    Wd = np.tile(np.r_[_yaw(-5.0), 0, 0, 6.0, 0, 0, 0], (600, 1))
    Va = rng.normal(3.0, 0.3, size=(200, 2))
    Wa = np.tile(np.r_[_yaw(30.0), 0, 0, 9.0, 0, 0, 0], (200, 1))
    Wd[:, 4:] += rng.normal(0, 0.05, size=(600, 6))
    Wa[:, 4:] += rng.normal(0, 0.05, size=(200, 6))
    base = GmmSkillPolicy(n_components=2, n_init=1, seed=0).fit(Vd, Wd)
    V, W, _ = aggregate_nodes(Vd, Wd, Va, Wa, dagger_fraction=0.25)
    pol = refit_policy(base, V, W)
    assert pol.n_components == base.n_components and pol.seed == base.seed
    far = pol.predict(np.array([[3.0, 3.0]])).w[0]
    near = pol.predict(np.array([[0.0, 0.0]])).w[0]
    assert quat_geodesic_deg(far[:4], _yaw(30.0)) < 3.0 and abs(far[6] - 9.0) < 0.5
    assert quat_geodesic_deg(near[:4], _yaw(-5.0)) < 3.0
    assert quat_geodesic_deg(base.predict(np.array([[3.0, 3.0]])).w[0, :4], _yaw(30.0)) > 20


def test_nodes_round_trip_and_refuse_a_bad_file(tmp_path):
    nodes = DaggerNodes.empty(3).extend(np.ones((4, 3)), np.zeros((4, 10)), 1, 13, 1)
    nodes = nodes.extend(np.zeros((2, 3)), np.ones((2, 10)), 2, 5, 1)
    back = DaggerNodes.load(nodes.save(tmp_path / "n.npz"))
    assert len(back) == 6 and back.round.tolist() == [1] * 4 + [2] * 2
    np.testing.assert_array_equal(back.V, nodes.V)
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(DaggerError, match="bad.npz"):
        DaggerNodes.load(tmp_path / "bad.npz")


# ----------------------------------------------------------------- in the Drake loop (tiny)


@pytest.fixture(scope="module")
def tiny_setup(tmp_path_factory):
    """A 6 s varied-placement demonstration of volunteer 1 and a relative model (H = 0.5 s,
    K = 2) on the shipped encoder."""
    from drake_us.demos.generate import GenerationConfig, generate_dataset
    from drake_us.resources import default_model_dir
    from drake_us.skills import SkillModel
    from drake_us.skills.pipeline import fit_skill_model, load_split_arrays

    d = tmp_path_factory.mktemp("dagger")
    cfg = GenerationConfig(volunteers=(1,), demos=1, duration_s=6.0, align_s=(1.0, 1.0),
                           start_placements="random")
    data, _ = generate_dataset(d / "p.h5", cfg, workers=1)
    arr = load_split_arrays(data, "inter-patient", "train")
    enc = SkillModel.load(default_model_dir()).encoder
    model = fit_skill_model(arr.images, arr.w, arr.episode, encoder=enc, target="relative",
                            horizon_s=0.5, rate_hz=arr.rate_hz,
                            policy_kwargs={"n_components": 2, "n_init": 1}, train_mc=False,
                            bic_ks=(), progress=False)
    model.save(d / "rel")
    return d, data, d / "rel"


def test_shadow_expert_labels_without_driving(tiny_setup):
    from dataclasses import replace

    from drake_us.examination.benchmark import run_episode
    from drake_us.examination.dagger import (
        DaggerConfig,
        collection_episodes,
        episode_nodes,
        run_dagger_episode,
    )

    d, _, rel = tiny_setup
    cfg = DaggerConfig(episodes_per_round=1, scan_s=1.5, align_s=0.5)
    (ep,) = collection_episodes(rel, (1, 2), 1, cfg)
    assert ep.volunteer in (1, 2) and ep.policy == "skill" and not ep.placement.is_nominal
    assert collection_episodes(rel, (1, 2), 1, cfg) == [ep]          # seeded
    assert collection_episodes(rel, (1, 2), 2, cfg)[0].placement != ep.placement
    res = run_dagger_episode(ep)
    t = res["ticks"]
    n = t["time"].size
    assert n >= 15 and t["feature"].shape == (n, 40) and t["expert_w"].shape == (n, 10)
    np.testing.assert_allclose(np.diff(t["time"]), 0.1, atol=1e-9)
    scan = t["phase"] == 2
    assert scan.any() and (t["expert_phase"][scan] != 0).all()   # the expert examines in SCAN
    # the shadow changes nothing in the loop: the same episode without it scores the same (to
    # the integrator's rounding: the recorder's publish times are extra step boundaries)
    plain = run_episode(replace(ep, trace=False))
    assert plain["long_axis_frames"] == res["long_axis_frames"]
    for k in ("coverage", "force_rmse_N", "max_force_N"):
        assert plain[k] == pytest.approx(res[k], rel=1e-6, abs=1e-9), k
    V, W = episode_nodes(res, 5, None)
    assert V.shape[0] == W.shape[0] > 0 and V.shape[1] == 40
    assert np.all(W[:, 0] >= 0) and np.all(W[:, 6] > 0)        # the expert presses


def test_dagger_command_end_to_end(tiny_setup, capsys):
    from drake_us.cli import main as cli_main
    from drake_us.skills import SkillModel

    d, data, rel = tiny_setup
    out = d / "dag"
    rc = cli_main(["dagger", "--model", str(rel), "--data", str(data), "--out", str(out),
                   "--episodes", "1", "--scan-s", "1.5", "--align-s", "0.5",
                   "--dagger-fraction", "0.5"])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["final_model"] == str(out / "round1")
    m = SkillModel.load(out / "round1")
    assert (m.target, m.horizon_s) == ("relative", 0.5) and m.mc is None
    doc = json.loads((out / "dagger.json").read_text())
    r1 = doc["rounds"][0]
    nodes = DaggerNodes.load(out / "nodes.npz")
    assert r1["nodes_dagger_total"] == len(nodes) == r1["fit_nodes_dagger"] > 0
    assert r1["fit_nodes_demo"] == len(nodes)                       # fraction 0.5
    assert m.metadata["dagger"]["nodes_dagger"] == len(nodes)
    # a second round continues the run: its nodes grow, round 1's stay
    rc = cli_main(["dagger", "--model", str(rel), "--data", str(data), "--out", str(out),
                   "--episodes", "1", "--scan-s", "1.5", "--align-s", "0.5",
                   "--dagger-fraction", "0.5", "--rounds", "2", "--resume"])
    assert rc == 0 and json.loads(capsys.readouterr().out)["final_model"] == str(out / "round2")
    doc = json.loads((out / "dagger.json").read_text())
    assert [r["round"] for r in doc["rounds"]] == [1, 2]
    nodes2 = DaggerNodes.load(out / "nodes.npz")
    assert len(nodes2) == doc["rounds"][1]["nodes_dagger_total"] >= len(nodes)
    np.testing.assert_array_equal(nodes2.V[:len(nodes)], nodes.V)
    assert set(nodes2.round.tolist()) <= {1, 2}
    # a finished run is not overwritten without --resume
    rc = cli_main(["dagger", "--model", str(rel), "--data", str(data), "--out", str(out)])
    assert rc == 2 and "--resume" in capsys.readouterr().err
    # a non-relative model and bad options are one clear error
    rc = cli_main(["dagger", "--model", str(d / "nope"), "--data", str(data), "--out",
                   str(out)])
    assert rc == 2 and "no such model directory" in capsys.readouterr().err
    rc = cli_main(["dagger", "--model", str(rel), "--data", str(data), "--out",
                   str(d / "other"), "--rounds", "0"])
    assert rc == 2 and "rounds" in capsys.readouterr().err
