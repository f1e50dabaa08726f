"""McPolicySystem: the MC baseline in the loop answers from its candidate pool, reproducibly."""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from drake_us.skills import McBaseline
from drake_us.systems.policies import McPolicySystem


@pytest.fixture(scope="module")
def mc():
    rng = np.random.default_rng(0)
    V = rng.normal(size=(300, 8))
    q = rng.normal(size=(300, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q *= np.sign(q[:, :1])
    W = np.concatenate([q, rng.normal(size=(300, 2)), 5 + 5 * rng.random((300, 1)),
                        rng.normal(size=(300, 3)) * 0.1], axis=1)
    return McBaseline(hidden=(16,), epochs=2, seed=0).fit(V, W)


def _run(mc, seed, t=0.35, n=50):
    b = DiagramBuilder()
    feature = b.AddSystem(ConstantVectorSource(np.linspace(-1, 1, 8)))
    stamp = b.AddSystem(ConstantVectorSource([0.0]))
    pol = b.AddSystem(McPolicySystem(mc, n_candidates=n, seed=seed))
    b.Connect(feature.get_output_port(), pol.GetInputPort("feature"))
    b.Connect(stamp.get_output_port(), pol.GetInputPort("image_stamp_s"))
    d = b.Build()
    sim = Simulator(d)
    sim.AdvanceTo(t)
    ctx = pol.GetMyContextFromRoot(sim.get_context())
    return {n: np.array(pol.GetOutputPort(n).Eval(ctx)) for n in
            ("w_target", "q_SP_target", "wrench_target", "valid", "stable", "component")}


def test_mc_policy_answers_from_the_pool_and_reproduces(mc):
    a, b = _run(mc, 3), _run(mc, 3)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])  # same seed, same run
    w = a["w_target"]
    assert a["valid"][0] == 1.0 and a["stable"][0] == 1.0 and a["component"][0] == -1.0
    # the best candidate is one of the pool's rows (quaternion canonical, w >= 0)
    assert np.min(np.abs(mc.pool_ - w).max(axis=1)) < 1e-9
    np.testing.assert_array_equal(a["q_SP_target"], w[:4])
    np.testing.assert_array_equal(a["wrench_target"], w[4:])
    # tick k draws from default_rng([seed, k]): with N = 1 the answer is that draw (ticks at
    # 0.004, 0.104, 0.204, 0.304 s: the last is k = 3)
    for seed in (3, 4):
        one = _run(mc, seed, n=1)["w_target"]
        idx = np.random.default_rng([seed, 3]).integers(0, mc.pool_.shape[0], size=(1, 1))
        np.testing.assert_array_equal(one, mc.pool_[idx[0, 0]])
    with pytest.raises(ValueError, match="n_candidates"):
        McPolicySystem(mc, n_candidates=0)
