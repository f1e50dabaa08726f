"""The shipped skill models by name: the paper's image-only GMM and the examination skill."""

from __future__ import annotations

import pytest

from drake_us.resources import (
    SHIPPED_MODELS,
    ResourceError,
    default_model_dir,
    examination_model_dir,
    shipped_model_dir,
)
from drake_us.skills.model import SkillModel
from drake_us.skills.targets import COMPOSED
from drake_us.station import load_scenario
from drake_us.systems import resolve_model_dir


def test_both_shipped_models_load_and_are_small():
    assert SHIPPED_MODELS == ("default", "examination")
    paper = SkillModel.load(default_model_dir(), mc=False)
    exam = SkillModel.load(examination_model_dir(), mc=False)
    assert paper.target == "absolute"  # the paper's node
    assert exam.target in COMPOSED  # composed with the measured pose in the loop
    for d in (default_model_dir(), examination_model_dir()):
        assert sum(p.stat().st_size for p in d.iterdir()) < 20e6
    with pytest.raises(ResourceError, match="choose from default, examination"):
        shipped_model_dir("best")


def test_skill_model_names_resolve_and_the_scan_runs_the_examination_skill():
    assert resolve_model_dir("") == default_model_dir()
    assert resolve_model_dir("default") == default_model_dir()
    assert resolve_model_dir("examination") == examination_model_dir()
    assert str(resolve_model_dir("runs/mine")) == "runs/mine"
    assert load_scenario("sim").skill.model == "examination"  # make scan / run_scan.py
    assert load_scenario("ci").skill.model == ""  # the CI station keeps the paper's model


def test_the_benchmark_runs_the_paper_skill_and_the_examination_skill_side_by_side():
    from drake_us.examination.benchmark import EXAMINATION_POLICY, make_plan

    plan = make_plan("quick", cases=(0,), volunteers=(13,))
    by_policy = {ep.policy: ep for ep in plan.episodes}
    assert EXAMINATION_POLICY in by_policy and "skill" in by_policy
    assert by_policy["skill"].model_dir == str(default_model_dir())
    assert by_policy[EXAMINATION_POLICY].model_dir == str(examination_model_dir())


def test_mc_of_a_model_without_an_mc_baseline_is_refused_when_planning():
    from drake_us.examination.benchmark import BenchmarkError, make_plan

    with pytest.raises(BenchmarkError, match="choose from .*skill:examination") as e:
        make_plan("tiny", policies=["mc:examination"])
    assert "mc:examination" not in str(e.value).split("choose from")[1]
