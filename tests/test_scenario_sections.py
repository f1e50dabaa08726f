"""One typed scenario for the whole run: controller and skill sections, one home per limit."""

from __future__ import annotations

import pytest
from pydrake.systems.framework import DiagramBuilder

from drake_us.resources import default_model_dir, scenario_names
from drake_us.station import MakeScanStation, ScenarioError, dump_scenario, load_scenario
from drake_us.systems import AddSkillScanController


def test_shipped_scenarios_are_package_data_and_round_trip():
    assert {"sim", "ci", "hardware"} <= set(scenario_names())
    for name in ("sim", "ci", "hardware"):
        s = load_scenario(name)
        again = load_scenario(scenario_text=dump_scenario(s))
        assert dump_scenario(again) == dump_scenario(s), name


def test_controller_limits_are_overridable_with_set():
    s = load_scenario("sim", overrides=["controller.supervisor.force_limit=20",
                                        "controller.mpc.w_force=2.0", "skill.torch_threads=2"])
    assert s.controller.supervisor.force_limit == 20.0
    assert s.controller.mpc.w_force == 2.0 and s.skill.torch_threads == 2
    assert "force_limit" not in dump_scenario(s).split("mpc:")[1].split("supervisor:")[0]


@pytest.mark.parametrize("override, needle", [
    ("controller.supervisor.force_margin=30", "force_margin"),
    ("controller.mpc.horizon_steps=0", "horizon_steps"),
    ("controller.target_filter.max_force_rate=-1", "TargetFilterConfig"),
    ("controller.supervisor.ft_timeout=nan", "SupervisorConfig"),
    ("skill.policy_offset_s=0.5", "policy_offset_s"),
    ("controller.mpc.force_limit=30", "force_limit"),  # not the MPC's: the supervisor's
])
def test_bad_controller_and_skill_settings_name_the_key(override, needle):
    with pytest.raises(ScenarioError, match=needle):
        load_scenario("ci", overrides=[override])


def test_staleness_limits_have_one_home():
    """The hardware scenario's F/T and video limits are the supervisor's, and no copy of them
    stands in the hardware section any more."""
    hw = load_scenario("hardware")
    text = dump_scenario(hw)
    assert "ft_timeout_s" not in text and "video_timeout_s" not in text
    assert "stale_after_s" not in text
    assert hw.controller.supervisor.ft_timeout == 0.5
    assert hw.controller.supervisor.image_timeout == 1.0
    assert load_scenario("sim").controller.supervisor.ft_timeout == 0.05


def test_composition_takes_its_settings_from_the_scenario():
    """AddSkillScanController(..., scenario=) gives a composing project run_scan's settings."""
    scenario = load_scenario("ci", overrides=["controller.supervisor.force_limit=20",
                                              "controller.supervisor.ft_timeout=0.5"])
    builder = DiagramBuilder()
    station = builder.AddSystem(MakeScanStation(scenario))
    systems = AddSkillScanController(builder, station, scenario=scenario)
    ctl = systems.controller
    assert ctl.config.supervisor.ft_timeout == 0.5
    assert ctl.mpc.force_limit == 20.0
    assert ctl.mpc.force_cap == 20.0 - scenario.controller.supervisor.force_margin
    assert systems.encoder.period_s == pytest.approx(1.0 / scenario.probe.image_rate_hz)
    assert default_model_dir().is_dir()
