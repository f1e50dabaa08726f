"""Scan numerics without a simulator: target smoothing and the run metrics."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from drake_us.control.targets import (
    TargetFilterConfig,
    filter_state,
    slerp_toward,
    target_filter_step,
)
from drake_us.geometry import quat_from_axis_angle, quat_geodesic_deg
from drake_us.scan.metrics import (
    distribution_distance,
    energy_distance,
    geodesic_deg,
    rmse,
    scan_metrics,
)

CFG = TargetFilterConfig()
finite = st.floats(-1.0, 1.0, allow_nan=False)


@given(st.lists(finite, min_size=4, max_size=4), st.lists(finite, min_size=4, max_size=4),
       st.floats(-30, 30), st.floats(-30, 30))
def test_filter_step_is_rate_limited_and_unit(q0, q1, f0, f1):
    q0, q1 = np.array(q0), np.array(q1)
    if np.linalg.norm(q0) < 1e-3 or np.linalg.norm(q1) < 1e-3:
        return
    x = filter_state(q0, f0)
    y = target_filter_step(x, q1, f1, 0.01, CFG)
    assert np.linalg.norm(y[:4]) == pytest.approx(1.0) and y[0] >= 0
    assert quat_geodesic_deg(x[:4], y[:4]) <= np.degrees(CFG.max_orientation_rate * 0.01) + 1e-6
    assert abs(y[4] - x[4]) <= CFG.max_force_rate * 0.01 + 1e-12
    # Never overshoots the target.
    assert min(x[4], f1) - 1e-12 <= y[4] <= max(x[4], f1) + 1e-12
    assert quat_geodesic_deg(y[:4], q1) <= quat_geodesic_deg(x[:4], q1) + 1e-6


def test_filter_converges_and_ignores_bad_targets():
    target = quat_from_axis_angle(np.array([0.0, 1.0, 0.0]), np.radians(10.0))
    x = filter_state([1, 0, 0, 0], 5.0)
    for _ in range(1000):  # 10 s
        x = target_filter_step(x, -target, 9.0, 0.01, CFG)  # -q: the same rotation
    assert quat_geodesic_deg(x[:4], target) < 0.01 and x[4] == pytest.approx(9.0, abs=1e-3)
    for bad in ([np.nan, 0, 0, 0], [0, 0, 0, 0]):
        np.testing.assert_array_equal(target_filter_step(x, bad, 3.0, 0.01, CFG), x)
    np.testing.assert_array_equal(target_filter_step(x, target, np.inf, 0.01, CFG), x)
    with pytest.raises(ValueError, match="max_force_rate"):
        TargetFilterConfig(max_force_rate=0.0)


def test_slerp_toward_takes_the_short_arc():
    q0 = np.array([1.0, 0, 0, 0])
    q1 = quat_from_axis_angle(np.array([1.0, 0, 0]), np.radians(40.0))
    half = slerp_toward(q0, -q1, 0.5, np.radians(90.0))
    assert quat_geodesic_deg(half, q0) == pytest.approx(20.0, abs=1e-6)
    capped = slerp_toward(q0, q1, 1.0, np.radians(5.0))
    assert quat_geodesic_deg(capped, q0) == pytest.approx(5.0, abs=1e-6)


def test_energy_distance_separates_distributions():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(400, 3)), rng.normal(size=(400, 3))
    c = rng.normal(size=(400, 3)) + np.array([2.0, 0, 0])
    assert energy_distance(a, b) < 0.05 < 1.0 < energy_distance(a, c)
    assert np.isnan(energy_distance(a[:1], b))


def test_distribution_distance_reference():
    rng = np.random.default_rng(1)
    demos = [rng.normal(size=(200, 10)) for _ in range(3)]
    like = distribution_distance(rng.normal(size=(200, 10)), demos)
    unlike = distribution_distance(rng.normal(size=(200, 10)) + 3.0, demos)
    assert like["energy_distance"] < 3 * like["reference_between_demos"] + 0.05
    assert unlike["energy_distance"] > 10 * like["energy_distance"]
    assert like["n_demos"] == 3 and like["n_demo_frames"] == 600
    with pytest.raises(ValueError, match="no demonstration"):
        distribution_distance(demos[0], [])


def test_scan_metrics_on_a_constructed_log():
    n = 1000
    phase = np.r_[np.zeros(100), np.ones(100), np.full(700, 2), np.full(100, 3)]
    target_fz = np.full(n, 8.0)
    fz = target_fz + np.where(np.arange(n) % 2, 0.3, -0.3)  # RMSE 0.3 N exactly
    fz[850] = 0.2  # a contact dropout in the scan phase
    w = np.zeros((n, 6))
    w[:, 2] = fz
    tq = np.tile([1.0, 0, 0, 0], (n, 1))
    q = np.tile(quat_from_axis_angle(np.array([0, 1.0, 0]), np.radians(2.0)), (n, 1))
    control = {"phase": phase, "wrench_true": w, "wrench": w + 0.01, "target_fz": target_fz,
               "quat": q, "target_quat": tq, "policy_quat": tq, "policy_fz": np.full(n, 30.0)}
    frames = {"phase": np.r_[np.zeros(20), np.full(70, 2), np.full(10, 3)],
              "kidney_fraction": np.r_[np.zeros(20), np.full(56, 0.1), np.zeros(24)],
              "stable": np.r_[np.ones(50), np.zeros(50)]}
    m = scan_metrics(control, frames)
    scan = phase == 2
    assert m["force_rmse_N"] == pytest.approx(rmse(fz[scan], 8.0))
    assert m["force_rmse_N"] == pytest.approx(np.sqrt((699 * 0.09 + 7.8**2) / 700))
    assert m["force_rmse_vs_policy_N"] == pytest.approx(rmse(fz[scan], 22.0))  # clipped
    assert m["orientation_rmse_deg"] == pytest.approx(2.0, abs=1e-6)
    assert m["contact_fraction"] == pytest.approx(699 / 700)
    assert m["kidney_visible_fraction"] == pytest.approx(56 / 70)
    assert m["adapted_fraction"] == pytest.approx(40 / 70)
    assert m["max_force_N"] == pytest.approx(8.3)
    assert geodesic_deg(q[:1], -q[:1])[0] == pytest.approx(0.0, abs=1e-5)


def test_scan_metrics_on_hardware_use_the_sensor():
    """Hardware has no ground-truth wrench (NaN): force figures come from the F/T reading."""
    n = 300
    phase = np.r_[np.zeros(50), np.full(250, 2)]
    meas = np.zeros((n, 6))
    meas[:, 2] = 6.0 + np.where(np.arange(n) % 2, 0.2, -0.2)
    tq = np.tile([1.0, 0, 0, 0], (n, 1))
    control = {"phase": phase, "wrench_true": np.full((n, 6), np.nan), "wrench": meas,
               "target_fz": np.full(n, 6.0), "quat": tq, "target_quat": tq, "policy_quat": tq,
               "policy_fz": np.full(n, 6.0)}
    frames = {"phase": np.full(30, 2), "kidney_fraction": np.zeros(30), "stable": np.ones(30)}
    m = scan_metrics(control, frames)
    assert m["force_source"] == "measured"
    assert m["force_rmse_N"] == pytest.approx(0.2)
    assert m["contact_fraction"] == 1.0 and m["max_force_N"] == pytest.approx(6.2)
