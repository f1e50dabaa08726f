"""Faults as a typed, validated scenario section, and their numerics per kind on small inputs
(drake_us.control.faults; no simulator)."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from drake_us.control.faults import (
    FAULT_KINDS,
    TARGET_JUMP_FORCE_N,
    FaultConfig,
    corrupt_image,
    corrupt_policy,
    corrupt_wrench,
    hold_arm_status,
    hold_command,
    noise_image,
    patient_displacement,
    tissue_change_times,
    tissue_modulus_scale,
)
from drake_us.geometry import quat_geodesic_deg
from drake_us.station import ScenarioError, dump_scenario, load_scenario


def F(kind, start=1.0, duration=None, magnitude=None):
    f = FaultConfig(kind=kind, start_s=start, duration_s=duration, magnitude=magnitude)
    f.validate()
    return f


# --------------------------------------------------------------------------- the scenario


def test_faults_load_from_yaml_and_round_trip():
    s = load_scenario("faults", scenario_text="""
faults:
  - {kind: ft_spike, start_s: 3.0}
  - {kind: patient_jolt, start_s: 4.0, magnitude: 0.01, duration_s: 0.2}
""")
    assert [f.kind for f in s.faults] == ["ft_spike", "patient_jolt"]
    spike, jolt = s.faults
    assert spike.value == 30.0 and spike.duration == pytest.approx(0.01)  # the kind's defaults
    assert jolt.value == 0.01 and jolt.duration == 0.2 and jolt.end_s == pytest.approx(4.2)
    again = load_scenario(scenario_text=dump_scenario(s))
    assert again.faults == s.faults


def test_shipped_scenarios_have_no_faults():
    for name in ("sim", "ci", "faults"):
        assert load_scenario(name).faults == []


@pytest.mark.parametrize("entry,message", [
    ("{kind: ft_bogus, start_s: 1}", "faults[0].kind: unknown fault kind 'ft_bogus'"),
    ("{kind: ft_spike, start_s: -1}", "faults[0].start_s"),
    ("{kind: ft_spike, start_s: .nan}", "faults[0].start_s"),
    ("{kind: ft_spike, start_s: 1, duration_s: 0}", "faults[0].duration_s"),
    ("{kind: ft_spike, start_s: 1, magnitude: .inf}", "faults[0].magnitude"),
    ("{kind: ft_spike, start_s: 1, magnitude: 1000}", "ft_spike needs -200 <= magnitude"),
    ("{kind: ft_silence, start_s: 1, magnitude: 3}", "ft_silence takes none"),
    ("{kind: patient_jolt, start_s: 1, magnitude: 0.2}", "patient_jolt needs 0 <= magnitude"),
    ("{kind: breathing_amplitude, start_s: 1, magnitude: 9}", "beyond flank breathing"),
])
def test_bad_faults_are_rejected_naming_the_entry(entry, message):
    with pytest.raises(ScenarioError, match=re.escape(message)):
        load_scenario("faults", overrides=[f"faults=[{entry}]"])


def test_patient_faults_need_the_breathing_joint():
    with pytest.raises(ScenarioError, match="needs patient.breathing.enabled"):
        load_scenario("ci", overrides=["faults=[{kind: patient_jolt, start_s: 1}]"])
    # breathing enabled with zero amplitude: the joint exists for the fault
    s = load_scenario("ci", overrides=["patient.breathing.enabled=true",
                                       "patient.breathing.amplitude_m=0",
                                       "faults=[{kind: patient_jolt, start_s: 1}]"])
    assert s.faults[0].kind == "patient_jolt"


def test_every_kind_has_a_group_and_valid_defaults():
    for kind, spec in FAULT_KINDS.items():
        f = FaultConfig(kind=kind, start_s=0.0)
        f.validate()
        assert spec.group in ("ft", "image", "arm", "patient", "tissue", "policy")
        assert f.duration > 0 and math.isfinite(f.value)


# --------------------------------------------------------------------------- numerics


W = np.array([0.1, -0.2, 8.0, 0.01, 0.02, -0.03])


def test_ft_spike_and_bias_add_to_fz_only_while_active():
    faults = [F("ft_spike", 1.0), F("ft_bias", 2.0, duration=1.0, magnitude=-5.0)]
    w, age = corrupt_wrench(faults, 1.005, W, {})
    assert w[2] == pytest.approx(38.0) and age == 0.0
    np.testing.assert_array_equal(np.delete(w, 2), np.delete(W, 2))
    assert corrupt_wrench(faults, 1.0101, W, {})[0][2] == pytest.approx(8.0)  # 10 ms later
    assert corrupt_wrench(faults, 2.5, W, {})[0][2] == pytest.approx(3.0)
    assert corrupt_wrench(faults, 3.0, W, {})[0][2] == pytest.approx(8.0)


def test_ft_silence_holds_and_ages_ft_stuck_holds_fresh():
    held = W + 1.0
    silence, stuck = [F("ft_silence", 1.0)], [F("ft_stuck", 1.0)]
    w, age = corrupt_wrench(silence, 1.2, W, {0: held})
    np.testing.assert_array_equal(w, held)
    assert age == pytest.approx(0.2)
    w, age = corrupt_wrench(stuck, 1.2, W, {0: held})
    np.testing.assert_array_equal(w, held)
    assert age == 0.0
    # after the window: live again
    w, age = corrupt_wrench(silence, 1.31, W, {0: held})
    np.testing.assert_array_equal(w, W)
    assert age == 0.0


def test_image_kinds():
    img = np.full((8, 8), 100, np.uint8)
    held = np.full((8, 8), 7, np.uint8)
    out, age, changed = corrupt_image([F("image_freeze")], 1.5, img, {0: held})
    assert changed and age == 0.0 and np.all(out == 7)
    out, age, changed = corrupt_image([F("image_stall")], 1.5, img, {0: held})
    assert changed and age == pytest.approx(0.5) and np.all(out == 7)
    out, _, changed = corrupt_image([F("image_black")], 1.5, img, {})
    assert changed and not out.any()
    out, _, changed = corrupt_image([F("image_noise")], 1.5, img, {}, seed=3)
    assert changed and out.std() > 50
    np.testing.assert_array_equal(out, noise_image(3, 0, 1.5, (8, 8)))  # reproducible
    assert not np.array_equal(out, noise_image(4, 0, 1.5, (8, 8)))
    half, _, _ = corrupt_image([F("image_noise", magnitude=0.5)], 1.5, img, {}, seed=3)
    np.testing.assert_allclose(half, np.rint(0.5 * 100 + 0.5 * out.astype(float)), atol=1)
    out, age, changed = corrupt_image([F("image_black")], 0.5, img, {})  # not yet
    assert out is img and not changed and age == 0.0


def test_arm_status_and_command_hold():
    live, held = np.arange(21.0), -np.arange(21.0)
    f = [F("arm_status_stale")]
    np.testing.assert_array_equal(hold_arm_status(f, 1.1, live, {0: held}), held)
    np.testing.assert_array_equal(hold_arm_status(f, 0.9, live, {0: held}), live)
    np.testing.assert_array_equal(hold_arm_status(f, 1.1, live, {}), live)  # nothing captured
    cmd, last = np.ones(14), np.zeros(14)
    g = [F("arm_command_lost")]
    np.testing.assert_array_equal(hold_command(g, 1.1, cmd, {0: last}), last)
    np.testing.assert_array_equal(hold_command(g, 1.4, cmd, {0: last}), cmd)


def test_policy_kinds():
    q = np.array([1.0, 0.0, 0.0, 0.0])
    w = np.array([0.0, 0.0, 6.0, 0.0, 0.0, 0.0])
    qn, wn = corrupt_policy([F("policy_nan")], 1.1, q, w)
    assert np.all(np.isnan(qn)) and np.all(np.isnan(wn))
    qo, wo = corrupt_policy([F("policy_ood")], 1.1, q, w)
    assert wo[2] == 200.0 and quat_geodesic_deg(qo, q) == pytest.approx(90.0)
    qj, wj = corrupt_policy([F("target_jump", magnitude=0.3)], 1.1, q, w)
    assert wj[2] == pytest.approx(6.0 + TARGET_JUMP_FORCE_N)
    assert quat_geodesic_deg(qj, q) == pytest.approx(np.degrees(0.3))
    q2, w2 = corrupt_policy([F("policy_nan")], 2.0, q, w)  # after the window
    np.testing.assert_array_equal(q2, q)
    np.testing.assert_array_equal(w2, w)


def test_patient_displacement_breathing_jolt_away_and_amplitude():
    A, T = 0.004, 4.0
    d, v = patient_displacement(1.0, A, T)
    assert d == pytest.approx(0.5 * A) and v == pytest.approx(0.5 * A * 2 * np.pi / T)
    jolt = [F("patient_jolt", 1.0)]  # 15 mm in 0.1 s, then stays
    d0, _ = patient_displacement(1.0, 0.0, T, jolt)
    dm, vm = patient_displacement(1.05, 0.0, T, jolt)
    d1, v1 = patient_displacement(1.2, 0.0, T, jolt)
    assert d0 == 0.0 and dm == pytest.approx(0.0075) and vm == pytest.approx(0.015 * 1.5 / 0.1)
    assert d1 == pytest.approx(0.015) and v1 == 0.0
    d_away, _ = patient_displacement(1.5, 0.0, T, [F("patient_away", 1.0)])
    assert d_away == pytest.approx(-0.015)
    amp = [F("breathing_amplitude", 0.0, duration=8.0, magnitude=3.0)]
    assert patient_displacement(2.0, A, T, amp)[0] == pytest.approx(3 * A)  # mid-window
    assert patient_displacement(2.0, A, T)[0] == pytest.approx(A)
    # the velocity is the derivative of the displacement, ramps included
    for t in (0.1, 0.3, 1.05, 7.8):
        h = 1e-6
        num = (patient_displacement(t + h, A, T, amp + jolt)[0]
               - patient_displacement(t - h, A, T, amp + jolt)[0]) / (2 * h)
        assert patient_displacement(t, A, T, amp + jolt)[1] == pytest.approx(num, rel=1e-4,
                                                                            abs=1e-9)


def test_tissue_modulus_scale_ramps_in_steps_and_change_times_cover_them():
    f = [F("tissue_stiffening", 2.0, duration=1.0, magnitude=3.0)]
    assert tissue_modulus_scale(f, 1.99) == 1.0
    assert tissue_modulus_scale(f, 2.0) == pytest.approx(1.2)   # first of 10 steps
    assert tissue_modulus_scale(f, 2.1) == pytest.approx(2.2)
    assert tissue_modulus_scale(f, 2.5) == pytest.approx(3.0)
    assert tissue_modulus_scale(f, 2.99) == pytest.approx(1.2)  # relaxing
    assert tissue_modulus_scale(f, 3.0) == 1.0
    times = tissue_change_times(f)
    assert times[0] == 2.0 and times[-1] == 3.0 and len(times) == 22
    # piecewise constant between the change times
    for a, b in zip(times[:-1], times[1:], strict=True):
        assert tissue_modulus_scale(f, a) == tissue_modulus_scale(f, 0.5 * (a + b))
