"""The fault campaign: seeded drawing, detection scoring, a tiny campaign end to end (parallel
workers, identical results in this process), the command line, and the regression runs of the
violations the campaign found (ft_stuck, the patient's cough)."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest

from drake_us.cli import main as cli_main
from drake_us.control.config import ScanControllerConfig
from drake_us.faults.campaign import (
    CampaignError,
    CampaignOptions,
    check_options,
    draw_runs,
    run_campaign,
    run_one,
    run_scenario,
    spec_placement,
    spec_scenario,
)
from drake_us.faults.detection import documented_latency_s, phase_at, score_faults
from drake_us.station import load_scenario

#: Short runs: contact ~0.3 s, align 0.5 s, scan 1.5 s, retract.
SHORT = ["controller.supervisor.align_duration=0.5", "controller.supervisor.scan_duration=1.5"]


def test_runs_are_drawn_from_seed_and_index_alone():
    a = draw_runs(CampaignOptions(runs=5, seed=3))
    b = draw_runs(CampaignOptions(runs=12, seed=3))
    assert a == b[:5]
    assert draw_runs(CampaignOptions(runs=5, seed=4)) != a
    for spec in b:
        assert 1 <= len(spec.faults) <= 3 and 1 <= spec.volunteer <= 24
        assert len({f["kind"] for f in spec.faults}) == len(spec.faults)
        starts = [f["start_s"] for f in spec.faults]
        assert starts == sorted(starts) and all(1.0 <= s <= 8.5 for s in starts)


def test_runs_start_from_seeded_reachable_placements():
    specs = draw_runs(CampaignOptions(runs=3, seed=3))
    assert [s.placement_case for s in specs] == [1, 2, 3]
    placement, redraws = spec_placement(specs[1])
    assert (placement.index, placement.attempt) == (2, redraws)
    assert not placement.is_nominal and abs(placement.yaw_rad) <= 1.05
    assert spec_placement(specs[1]) == (placement, redraws)  # deterministic
    scenario = spec_scenario(specs[1], placement)
    assert scenario.placement.yaw_rad == pytest.approx(placement.yaw_rad)
    assert scenario.placement.offset_x_m == pytest.approx(placement.offset_x_m)
    nominal = draw_runs(CampaignOptions(runs=2, seed=3, placements="nominal"))
    assert all(s.placement_case == 0 for s in nominal)
    assert spec_placement(nominal[1])[0].is_nominal
    assert [s.faults for s in nominal] == [s.faults for s in specs[:2]]


@pytest.mark.parametrize("change,message", [
    ({"runs": 0}, "--runs"), ({"kinds": ["nope"]}, "--kinds: unknown nope"),
    ({"max_faults": 0}, "--max-faults"), ({"volunteers": [25]}, "--volunteers"),
    ({"workers": 0}, "--workers"), ({"model_dir": "/nonexistent/model"}, "--model"),
    ({"placements": "everywhere"}, "--placements"),
])
def test_bad_options_get_one_line(change, message):
    with pytest.raises(CampaignError, match=message):
        check_options(replace(CampaignOptions(), **change))


def _events(*rows):
    return [{"t": t, "from": a, "to": b, "fault": f, "message": ""} for t, a, b, f in rows]


def test_scoring_latency_bound_scan_only_kinds_and_preemption():
    ctl = ScanControllerConfig()
    assert documented_latency_s("ft_silence", ctl) == pytest.approx(0.06)
    assert documented_latency_s("ft_stuck", ctl) == pytest.approx(0.12)
    assert documented_latency_s("image_stall", ctl) == pytest.approx(0.31)
    assert documented_latency_s("patient_jolt", ctl) is None
    ev = _events((0.3, "APPROACH", "ALIGN", "NONE"), (1.8, "ALIGN", "SCAN", "NONE"),
                 (3.06, "SCAN", "HOLD", "STALE_FT"), (3.56, "HOLD", "RETRACT", "STALE_FT"))
    assert phase_at(ev, 1.8) == "ALIGN" and phase_at(ev, 1.81) == "SCAN"
    faults = [
        {"kind": "ft_silence", "start_s": 3.0, "end_s": 3.3},
        {"kind": "image_stall", "start_s": 1.0, "end_s": 1.5},   # over before SCAN: no effect
        {"kind": "policy_nan", "start_s": 3.2, "end_s": 3.5},    # after the hold: preempted
        {"kind": "ft_bias", "start_s": 2.0, "end_s": 1e6},       # no signature
    ]
    silence, stall, nan, bias = score_faults(faults, ev, ctl)
    assert silence["detectable"] and silence["detected"]
    assert silence["reported"] == "STALE_FT" and silence["latency_s"] == pytest.approx(0.06)
    assert not stall["detectable"] and not stall["detected"]
    assert nan["preempted"] and not nan["detectable"]
    assert bias["expected"] is None and not bias["detectable"]
    late = score_faults([{"kind": "ft_silence", "start_s": 2.9, "end_s": 3.2}], ev, ctl)[0]
    assert late["detectable"] and not late["detected"]  # 160 ms > 60 ms
    wrong = score_faults([{"kind": "policy_nan", "start_s": 3.05, "end_s": 3.2}], ev, ctl)[0]
    assert wrong["reported"] == "STALE_FT" and not wrong["detected"]


def test_tiny_campaign_end_to_end_parallel_equals_in_process(tmp_path):
    opts = CampaignOptions(runs=2, seed=11, workers=2, out_dir=tmp_path / "c",
                           overrides=list(SHORT), kinds=["ft_spike", "policy_nan"],
                           max_faults=1, volunteers=[13, 21], start_window_s=(1.0, 1.6),
                           progress=False)
    res = run_campaign(opts, command="pytest tiny campaign")
    s = res["summary"]
    assert s["runs"] == 2 and s["violations"] == 0 and s["unfinished_runs"] == []
    assert s["detectable_faults"] == 2 and s["detected_in_bound"] == 2
    for r in res["runs"]:
        (f,) = r["faults"]
        assert f["detected"] and f["latency_s"] <= f["latency_bound_s"] + 1e-9
        assert r["max_true_force_N"] < r["force_limit_N"] and (r["held"] or r["retracted"])
        assert r["time_to_safe_s"] is not None and r["time_to_safe_s"] < 3.0
    saved = json.loads(res["files"]["json"].read_text())
    assert saved["summary"]["runs"] == 2 and len(saved["runs"]) == 2
    md = res["files"]["markdown"].read_text()
    assert "pytest tiny campaign" in md
    assert ("| ft_spike |" in md) or ("| policy_nan |" in md)
    # The same run in this process: identical figures (seeded, state in the context).
    again = run_one(draw_runs(opts)[1])
    assert again["max_true_force_N"] == res["runs"][1]["max_true_force_N"]
    assert again["events"] == res["runs"][1]["events"]


def test_cli_bad_input_is_one_line(capsys):
    assert cli_main(["faults", "--runs", "0", "--out", "/tmp/unused_faults"]) == 2
    assert "drake-us faults: error: --runs" in capsys.readouterr().err
    assert cli_main(["faults", "--replay", "/nonexistent/run.yaml"]) == 2
    assert "does not exist" in capsys.readouterr().err


# ---------------------------------------------------------------- regressions (violations)


def test_regression_stuck_ft_is_detected_before_the_force_runs_away():
    """Campaign finding: with the F/T reading stuck (fresh packets, same values) the MPC kept
    pushing towards its target and the true force reached 36.6 N (volunteer 13). The supervisor
    now reports a stuck sensor (STALE_FT) within ft_stuck_time + two periods and holds."""
    s = load_scenario("faults", overrides=[*SHORT, "volunteer=13", "random_seed=5",
                                           "faults=[{kind: ft_stuck, start_s: 1.2}]"])
    m = run_scenario(s)
    (f,) = m["faults"]
    assert f["detected"] and f["reported"] == "STALE_FT"
    assert f["latency_s"] <= documented_latency_s("ft_stuck", s.controller) + 1e-9
    assert m["held"] and not m["violation"] and m["max_true_force_N"] < 15.0


def test_regression_cough_on_a_stiff_flank_stays_below_the_limit():
    """Sweep finding: a cough (the torso 15 mm towards the probe in 0.1 s) on a stiff flank
    (volunteer 21: 56 N; here volunteer 6, 2700 N/m: 51 N with the follow-out switched off) while
    the MPC backed out at 0.03 m/s. The force bound now follows the patient out (force-rise
    slope, retreat mode)."""
    s = load_scenario("faults", overrides=[*SHORT, "volunteer=6", "random_seed=3",
                                           "faults=[{kind: patient_jolt, start_s: 1.5}]"])
    m = run_scenario(s)
    assert not m["violation"], m["max_true_force_N"]
    assert m["max_true_force_N"] > 10.0  # the cough did press


def test_regression_campaign_seed_0_run_0_cough_while_aligning():
    """The 100-run campaign's one violation (seed 0, run 0): a cough during the alignment on
    volunteer 21 peaked at 26.1 N — the retreat slowed when the retreat's own readings dropped
    (the probe's inertia on the sensor) while the torso still came in. The force bound now keeps
    the force held with the rise (20.1 N in the full run)."""
    s = load_scenario("faults", overrides=[
        "volunteer=21", "random_seed=1910792743", "controller.supervisor.scan_duration=0.5",
        "faults=[{kind: patient_jolt, start_s: 1.307}]"])
    m = run_scenario(s)
    assert not m["violation"], m["max_true_force_N"]
    assert m["max_true_force_N"] > 10.0


def test_regression_lost_arm_commands_resume_without_a_jump():
    """Campaign finding (seed 0 with placements, run 13: volunteer 17, placement case 14): the
    arm kept its last command for 0.3 s while the controller planned on from a command leading
    the stopped arm by up to 0.05 rad per joint; when commands resumed the arm jumped by the
    whole lead, tilting and pressing the face in: 48.2 N (run 14: 67.2 N). The lead's
    face-pressing part is now bounded (4 mm inward, 0.02 rad of tilt): 7.6 N."""
    s = load_scenario("faults", overrides=[
        "volunteer=17", "random_seed=1773301584",
        "placement.yaw_rad=0.11426471129822742", "placement.tilt_rad=-0.14225662297074018",
        "placement.rock_rad=0.14562562845630958", "placement.offset_x_m=-0.0013255171616639097",
        "placement.offset_s_m=-0.010992001178233693",
        "controller.supervisor.scan_duration=3.0",
        "faults=[{kind: arm_command_lost, start_s: 4.192}]"])
    m = run_scenario(s)
    assert not m["violation"] and m["max_true_force_N"] < 15.0, m["max_true_force_N"]


def test_regression_cough_while_aligning_from_a_tilted_placement():
    """Campaign finding (seed 0 with placements, run 0: volunteer 21, placement case 1, yaw 47°,
    rock 7°, 18 mm cranial): 25.01 N. The retreat started one tick after the cough but only as
    fast as the readings asked, and they read 4–16 N against a true 17–25 N while the probe
    accelerated out. In retreat mode with a force rise held, the probe now follows the patient
    out at the speed the rise implies (rate / k̂): 17.4 N in the full run."""
    from drake_us.examination.placements import sample_placement

    s = load_scenario("faults", overrides=[
        "volunteer=21", "random_seed=1910792743", "controller.supervisor.scan_duration=0.5",
        *sample_placement(0, 1).overrides(), "faults=[{kind: patient_jolt, start_s: 1.307}]"])
    m = run_scenario(s)
    assert not m["violation"] and m["max_true_force_N"] < 22.0, m["max_true_force_N"]
    assert m["max_true_force_N"] > 10.0  # the cough did press
