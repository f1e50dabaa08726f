"""The relative (forward-looking) skill target: node construction, composition, the policy
system composing with the measured pose, the model directory's target kind, training with a
reused encoder."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from pydrake.systems.analysis import Simulator

from drake_us.demos.strategy import orientation
from drake_us.geometry import quat_from_axis_angle, quat_geodesic_deg, quat_multiply
from drake_us.resources import default_model_dir
from drake_us.skills.mae import MaeConfig, MaeEncoder, MaskedAutoencoder
from drake_us.skills.model import ModelLoadError, SkillModel
from drake_us.skills.patches import select_fixed_indices
from drake_us.skills.pipeline import fit_skill_model
from drake_us.skills.policy import GmmSkillPolicy, SkillPrediction
from drake_us.skills.synthetic import make_demo_data
from drake_us.skills.targets import (
    TargetError,
    check_target,
    compose_target,
    horizon_frames,
    relative_targets,
)
from drake_us.systems.skills import SkillPolicySystem

TINY = MaeConfig(embed_dim=16, depth=1, num_heads=2, decoder_dim=16, decoder_depth=1,
                 decoder_heads=2)


def _turning_sequence(n: int, base: np.ndarray, rate: float, dt: float) -> np.ndarray:
    """q_SP(t) = base ⊗ Rz(rate t): a probe tilted by ``base`` turning about its own beam."""
    return np.stack([quat_multiply(base, quat_from_axis_angle([0, 0, 1], rate * k * dt))
                     for k in range(n)])


def test_relative_node_is_the_rotation_over_the_horizon_in_the_probe_frame():
    dt, rate, h = 0.1, np.radians(20.0), 5                       # 20°/s, 0.5 s ahead
    base = orientation(np.radians(40.0), np.radians(10.0), np.radians(-8.0))
    q = _turning_sequence(30, base, rate, dt)
    wrench = np.zeros((30, 6))
    wrench[:, 2] = np.linspace(2.0, 12.0, 30)                    # fz ramps
    W = np.concatenate([q, wrench], axis=1)
    ep = np.repeat([7, 8], 15)                                   # two episodes of 15 frames
    rows, W_rel = relative_targets(W, ep, h)
    # only frames whose t + h stays in their own episode
    np.testing.assert_array_equal(rows, np.r_[0:10, 15:25])
    # the turn about the probe's beam z_P by rate * h * dt, whatever the base tilt
    expect = quat_from_axis_angle([0, 0, 1], rate * h * dt)
    np.testing.assert_allclose(W_rel[:, :4], np.tile(expect, (rows.size, 1)), atol=1e-12)
    np.testing.assert_allclose(W_rel[:, 4:], wrench[rows + h])   # the wrench at t + H
    assert np.all(W_rel[:, 0] >= 0)                              # canonical
    # composing with the pose at t gives the pose at t + H
    np.testing.assert_allclose(quat_geodesic_deg(compose_target(q[rows], W_rel[:, :4]),
                                                 q[rows + h]), 0.0, atol=1e-6)
    # a left reference change (another start frame) does not change the relative target
    ref = quat_from_axis_angle([1, 1, 0], 0.7)
    W2 = W.copy()
    W2[:, :4] = quat_multiply(ref, q)
    np.testing.assert_allclose(relative_targets(W2, ep, h)[1], W_rel, atol=1e-12)


def test_target_checks():
    assert check_target("absolute", None) == ("absolute", None)
    assert check_target("relative", 1) == ("relative", 1.0)
    for kind, hz in (("relative", None), ("relative", 0.0), ("relative", 20.0),
                     ("absolute", 1.0), ("sideways", None)):
        with pytest.raises(TargetError):
            check_target(kind, hz)
    assert horizon_frames(1.0, 10.0) == 10 and horizon_frames(0.01, 10.0) == 1
    with pytest.raises(TargetError, match="horizon"):
        relative_targets(np.zeros((4, 10)), np.zeros(4), 0)
    with pytest.raises(TargetError, match="q_rel"):
        compose_target([1, 0, 0, 0], [0, 0, 0, 0])


class _FixedPolicy:
    """A stand-in policy whose prediction is a fixed (q_rel, wrench)."""

    v_dim_ = 3
    condition_on_state = False

    def __init__(self, w):
        self.w = np.asarray(w, dtype=np.float64)[None]

    def predict(self, V, W_prev=None):
        return SkillPrediction(w=self.w, stable=np.array([True]), log_likelihood=np.zeros(1),
                               component=np.zeros(1, np.int64), mahalanobis=np.zeros(1),
                               covariance=np.zeros((1, 10, 10)), w_gmr=self.w)


def test_policy_system_composes_the_relative_target_with_the_measured_pose():
    q_rel = quat_from_axis_angle([0, 0, 1], np.radians(15.0))
    w = np.concatenate([q_rel, [0.1, 0.0, 9.0, 0.0, 0.0, 0.0]])
    sys_ = SkillPolicySystem(_FixedPolicy(w), target="relative")
    assert sys_.relative and sys_.HasInputPort("probe_pose_S")
    sim = Simulator(sys_)
    ctx = sim.get_mutable_context()
    sys_.GetInputPort("feature").FixValue(ctx, np.zeros(3))
    sys_.GetInputPort("image_stamp_s").FixValue(ctx, [0.0])
    with pytest.raises(RuntimeError, match="probe_pose_S"):
        sim.AdvanceTo(0.05)
    sys_ = SkillPolicySystem(_FixedPolicy(w), target="relative")
    sim = Simulator(sys_)
    ctx = sim.get_mutable_context()
    sys_.GetInputPort("feature").FixValue(ctx, np.zeros(3))
    sys_.GetInputPort("image_stamp_s").FixValue(ctx, [0.0])
    q_meas = orientation(np.radians(30.0), np.radians(5.0), 0.0)
    sys_.GetInputPort("probe_pose_S").FixValue(ctx, np.r_[-q_meas, 0.01, 0.0, 0.002])  # -q: same
    sim.AdvanceTo(0.05)
    q_cmd = sys_.GetOutputPort("q_SP_target").Eval(ctx)
    assert quat_geodesic_deg(q_cmd, quat_multiply(q_meas, q_rel)) < 1e-6
    assert quat_geodesic_deg(q_cmd, q_meas) == pytest.approx(15.0, abs=1e-6)
    assert q_cmd[0] >= 0
    np.testing.assert_allclose(sys_.GetOutputPort("wrench_target").Eval(ctx), w[4:])
    np.testing.assert_allclose(sys_.GetOutputPort("w_target").Eval(ctx)[:4], q_cmd)
    np.testing.assert_allclose(sys_.GetOutputPort("w_predicted").Eval(ctx), w)
    # the next tick composes with the pose measured then (the probe has turned)
    q_meas2 = quat_multiply(q_meas, quat_from_axis_angle([0, 0, 1], np.radians(5.0)))
    sys_.GetInputPort("probe_pose_S").FixValue(ctx, np.r_[q_meas2, 0.01, 0.0, 0.002])
    sim.AdvanceTo(0.15)
    assert quat_geodesic_deg(sys_.GetOutputPort("q_SP_target").Eval(ctx),
                             quat_multiply(q_meas2, q_rel)) < 1e-6
    # a non-finite pose: no prediction, flagged invalid
    sys_.GetInputPort("probe_pose_S").FixValue(ctx, np.full(7, np.nan))
    sim.AdvanceTo(0.25)
    assert sys_.GetOutputPort("valid").Eval(ctx)[0] == 0
    # an absolute policy has no pose input and outputs its prediction
    abs_sys = SkillPolicySystem(_FixedPolicy(w))
    assert not abs_sys.HasInputPort("probe_pose_S")
    with pytest.raises(ValueError, match="target"):
        SkillPolicySystem(_FixedPolicy(w), target="sideways")


class _StatePolicy(_FixedPolicy):
    """A state-conditioned stand-in: its rotation is the measured force (N) in degrees about z."""

    condition_on_state = True

    def predict(self, V, W_prev=None):
        assert W_prev is not None and W_prev.shape == (1, 10)
        w = self.w.copy()
        w[0, :4] = quat_from_axis_angle([0, 0, 1], np.radians(W_prev[0, 6]))
        return SkillPrediction(w=w, stable=np.array([True]), log_likelihood=np.zeros(1),
                               component=np.zeros(1, np.int64), mahalanobis=np.zeros(1),
                               covariance=np.zeros((1, 10, 10)), w_gmr=w)


def test_policy_system_with_a_state_conditioned_relative_policy_reads_both_inputs():
    w = np.concatenate([[1.0, 0, 0, 0], [0.0, 0.0, 8.0, 0.0, 0.0, 0.0]])
    sys_ = SkillPolicySystem(_StatePolicy(w), target="relative")
    assert sys_.HasInputPort("probe_pose_S") and sys_.HasInputPort("w_measured")
    sim = Simulator(sys_)
    ctx = sim.get_mutable_context()
    sys_.GetInputPort("feature").FixValue(ctx, np.zeros(3))
    sys_.GetInputPort("image_stamp_s").FixValue(ctx, [0.0])
    q_meas = orientation(np.radians(-20.0), 0.0, np.radians(4.0))
    sys_.GetInputPort("probe_pose_S").FixValue(ctx, np.r_[q_meas, 0.0, 0.0, 0.0])
    sys_.GetInputPort("w_measured").FixValue(ctx, np.r_[q_meas, 0.0, 0.0, 12.0, 0, 0, 0])
    sim.AdvanceTo(0.05)
    q_cmd = sys_.GetOutputPort("q_SP_target").Eval(ctx)
    assert quat_geodesic_deg(q_cmd, q_meas) == pytest.approx(12.0, abs=1e-6)  # 12 N -> 12°
    assert quat_geodesic_deg(q_cmd, quat_multiply(
        q_meas, quat_from_axis_angle([0, 0, 1], np.radians(12.0)))) < 1e-6


@pytest.fixture(scope="module")
def tiny_encoder():
    images, W, ep = make_demo_data(120, seed=5, episodes=3)
    torch.manual_seed(0)
    return MaeEncoder(MaskedAutoencoder(TINY), select_fixed_indices(images)), images, W, ep


def test_training_a_relative_model_with_a_reused_encoder(tiny_encoder, tmp_path):
    enc, images, W, ep = tiny_encoder
    model = fit_skill_model(images, W, ep, encoder=enc, target="relative", horizon_s=0.5,
                            rate_hz=10.0, policy_kwargs={"n_components": 2, "n_init": 1},
                            train_mc=False, bic_ks=(), progress=False)
    # the encoder is reused (its numpy form, with the same torch module inside)
    assert model.encoder.torch_encoder is enc and model.target == "relative"
    assert model.horizon_s == 0.5
    rep = model.metadata["training"]
    assert rep["mae"]["reused"] and rep["horizon_frames"] == 5
    rows, W_rel = relative_targets(W, ep, 5)
    assert rep["n_nodes_relative"] == rows.size == 120 - 3 * 5
    # the GMM was fitted on (v_t, w_rel(t)) nodes: its w-mean is theirs
    feats = model.encoder.features  # the features the pipeline fits on (numpy encoder)
    ref = GmmSkillPolicy(n_components=2, n_init=1).fit(feats(images)[rows], W_rel)
    np.testing.assert_allclose(model.policy.predict(feats(images[:4])).w,
                               ref.predict(feats(images[:4])).w, atol=1e-8)
    # the model directory records the target kind; it round-trips
    model.save(tmp_path / "m")
    cfg = json.loads((tmp_path / "m" / "config.json").read_text())
    assert cfg["target"] == {"kind": "relative", "horizon_s": 0.5}
    back = SkillModel.load(tmp_path / "m")
    assert (back.target, back.horizon_s) == ("relative", 0.5)
    # state-conditioned and relative: nodes (v_t, w_t, w_rel(t)), w_t the frame's own w
    cond = fit_skill_model(images, W, ep, encoder=enc, target="relative", horizon_s=0.5,
                           policy_kwargs={"n_components": 2, "n_init": 1,
                                          "condition_on_state": True},
                           train_mc=False, bic_ks=(), progress=False)
    assert cond.policy.condition_on_state and cond.target == "relative"
    ref = GmmSkillPolicy(n_components=2, n_init=1, condition_on_state=True).fit(
        feats(images)[rows], W[rows], W_rel)
    np.testing.assert_allclose(cond.policy.predict(feats(images[:4]), W[:4]).w,
                               ref.predict(feats(images[:4]), W[:4]).w, atol=1e-8)
    back = SkillModel.load(cond.save(tmp_path / "c"))
    assert back.policy.condition_on_state and back.target == "relative"


def test_model_directory_without_a_target_is_absolute_and_a_bad_one_is_refused(tiny_encoder,
                                                                               tmp_path):
    from drake_us.skills.model import MANIFEST, sha256_file

    enc, images, W, ep = tiny_encoder
    model = fit_skill_model(images, W, ep, encoder=enc, policy_kwargs={"n_components": 2,
                                                                       "n_init": 1},
                            train_mc=False, bic_ks=(), progress=False)
    d = model.save(tmp_path / "m")

    def rewrite(cfg):
        (d / "config.json").write_text(json.dumps(cfg))
        man = json.loads((d / MANIFEST).read_text())
        man["sha256"]["config.json"] = sha256_file(d / "config.json")
        (d / MANIFEST).write_text(json.dumps(man))

    cfg = json.loads((d / "config.json").read_text())
    assert cfg["target"] == {"kind": "absolute", "horizon_s": None}
    del cfg["target"]  # a model written before the option
    rewrite(cfg)
    assert SkillModel.load(d).target == "absolute"
    cfg["target"] = {"kind": "relative", "horizon_s": -1.0}
    rewrite(cfg)
    with pytest.raises(ModelLoadError, match="config.json.*horizon_s"):
        SkillModel.load(d)


def test_composition_api_wires_a_relative_model_to_the_measured_pose():
    """AddSkillScanController reads the model's target kind: a relative model's policy gets the
    station's probe.pose_S; the MC wiring refuses a relative model."""
    from dataclasses import replace

    from pydrake.systems.framework import DiagramBuilder

    from drake_us.station import MakeScanStation, load_scenario
    from drake_us.systems.policies import AddMcScanController
    from drake_us.systems.scan import AddSkillScanController

    shipped = SkillModel.load(default_model_dir())
    rng = np.random.default_rng(0)
    V = rng.normal(size=(200, shipped.encoder.dim))
    W = np.c_[np.ones(200), rng.normal(0, 0.05, (200, 3)), rng.normal(0, 1, (200, 6))]
    rel = replace(shipped, policy=GmmSkillPolicy(n_components=2, n_init=1).fit(V, W), mc=None,
                  target="relative", horizon_s=1.0)
    scenario = load_scenario("ci")
    builder = DiagramBuilder()
    station = builder.AddSystem(MakeScanStation(scenario))
    systems = AddSkillScanController(builder, station, rel, scenario=scenario)
    assert systems.policy.relative
    diagram = builder.Build()
    ctx = diagram.CreateDefaultContext()
    port = systems.policy.GetInputPort("probe_pose_S")
    pctx = systems.policy.GetMyContextFromRoot(ctx)
    assert port.HasValue(pctx)
    np.testing.assert_allclose(port.Eval(pctx), station.GetOutputPort("probe.pose_S").Eval(
        station.GetMyContextFromRoot(ctx)))
    builder = DiagramBuilder()
    station = builder.AddSystem(MakeScanStation(scenario))
    with pytest.raises(ValueError, match="relative"):
        AddMcScanController(builder, station, replace(shipped, target="relative",
                                                      horizon_s=1.0), scenario=scenario)


def _scan_like_orientations(rng, n_align=30, n_turn=20, n_hold=30, n_sweep=60, tremor_deg=0.3):
    """Alignment (still), a 40° turn about the beam, a hold, then a ±10° fan sweep; 10 Hz."""
    from drake_us.demos.strategy import orientation

    yaw = np.r_[np.zeros(n_align), np.linspace(0, np.radians(40), n_turn),
                np.full(n_hold + n_sweep, np.radians(40))]
    fan = np.r_[np.zeros(n_align + n_turn + n_hold),
                np.radians(10) * np.sin(2 * np.pi * np.arange(n_sweep) / 80.0)]
    jit = np.radians(tremor_deg) * rng.standard_normal((yaw.size, 3))
    return np.array([orientation(y + j[0], f + j[1], j[2]) for y, f, j in zip(yaw, fan, jit)])


def test_still_hold_finds_the_settled_view_not_the_alignment():
    from drake_us.skills.targets import still_hold

    q = _scan_like_orientations(np.random.default_rng(0))
    a, b = still_hold(q, 10.0)
    assert 50 <= a <= 56 and 76 <= b <= 82  # the 30-frame hold after the turn (±the window)
    assert still_hold(q[:45], 10.0) is None  # only the alignment: no settled view
    with pytest.raises(TargetError, match="finite"):
        still_hold(np.full((20, 4), np.nan), 10.0)


def test_goal_targets_rotate_to_the_hold_and_stop_at_its_end():
    from drake_us.skills.targets import goal_targets, still_hold

    rng = np.random.default_rng(1)
    q1, q2 = _scan_like_orientations(rng), _scan_like_orientations(rng)[:45]  # 2nd: no hold
    W = np.zeros((q1.shape[0] + q2.shape[0], 10))
    W[:, :4] = np.r_[q1, q2]
    W[:, 6] = np.r_[np.linspace(2, 12, q1.shape[0]), np.full(q2.shape[0], 5.0)]
    ep = np.r_[np.zeros(q1.shape[0], int), np.ones(q2.shape[0], int)]
    rows, Wg = goal_targets(W, ep, 10.0)
    a, b = still_hold(q1, 10.0)
    np.testing.assert_array_equal(rows, np.arange(b))  # up to the hold's end; none of episode 2
    q_hold = q1[(a + b - 1) // 2]
    for t in (0, 20, a, b - 1):  # composing with the frame's own orientation gives the hold's
        assert quat_geodesic_deg(compose_target(q1[t], Wg[t, :4]), q_hold) < 1e-6
    assert quat_geodesic_deg(Wg[0, :4], [1, 0, 0, 0]) == pytest.approx(40.0, abs=1.5)
    assert quat_geodesic_deg(Wg[b - 1, :4], [1, 0, 0, 0]) < 1.5  # at the hold: stay
    np.testing.assert_allclose(Wg[:, 6], np.median(W[a:b, 6]))
    assert check_target("goal", None) == ("goal", None)
    with pytest.raises(TargetError, match="no horizon"):
        check_target("goal", 1.0)


def test_training_a_goal_model_and_composing_it_in_the_loop(tiny_encoder, tmp_path):
    from drake_us.skills.targets import goal_targets

    enc, images, W, ep = tiny_encoder
    W = W.copy()
    rng = np.random.default_rng(2)
    for e in np.unique(ep):  # episodes of 40 frames: align, turn, a 2 s hold, a little sweep
        idx = np.flatnonzero(ep == e)
        W[idx, :4] = _scan_like_orientations(rng, 5, 10, 20, idx.size - 35)
    model = fit_skill_model(images, W, ep, encoder=enc, target="goal",
                            policy_kwargs={"n_components": 2, "n_init": 1},
                            train_mc=False, bic_ks=(), progress=False)
    rows, Wg = goal_targets(W, ep, 10.0)
    assert model.target == "goal" and model.horizon_s is None
    assert model.metadata["training"]["n_nodes_goal"] == rows.size > 0
    feats = model.encoder.features
    ref = GmmSkillPolicy(n_components=2, n_init=1).fit(feats(images)[rows], Wg)
    np.testing.assert_allclose(model.policy.predict(feats(images[:4])).w,
                               ref.predict(feats(images[:4])).w, atol=1e-8)
    back = SkillModel.load(model.save(tmp_path / "g"))
    assert back.target == "goal"
    sys_ = SkillPolicySystem(back.policy, target="goal")
    assert sys_.relative and sys_.HasInputPort("probe_pose_S")  # composed like relative
    with pytest.raises(Exception, match="holds still"):
        fit_skill_model(images[:30], W[:30] * 0 + [1, 0, 0, 0, 0, 0, 5, 0, 0, 0],
                        ep[:30], encoder=enc, target="goal", train_mc=False, bic_ks=(),
                        progress=False)
