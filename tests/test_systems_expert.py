"""The expert (synthetic sonographer) as a Drake system: ports, the shared strategy step, and a
short closed loop on the CI station."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput
from pydrake.systems.sensors import ImageLabel16I

from drake_us.anatomy import KIDNEY_LABELS, Tissue
from drake_us.cohort import volunteer
from drake_us.demos.strategy import (
    Phase,
    initial_state,
    orientation,
    orientation_angles,
    strategy_step,
    view_stats,
)
from drake_us.geometry import quat_geodesic_deg
from drake_us.systems.episode_recorder import EpisodeRecorder
from drake_us.systems.expert import (
    AddExpertScanController,
    ExpertSonographerSystem,
    expert_habits,
)
from drake_us.systems.skills import SkillPolicySystem


class _Policy:
    v_dim_ = 40
    condition_on_state = False


def _labels(kidney: bool = True) -> ImageLabel16I:
    img = ImageLabel16I(224, 224)
    a = np.full((224, 224), Tissue.VISCERA, np.int16)
    if kidney:
        a[90:150, 40:140] = Tissue.KIDNEY_CORTEX
    img.mutable_data[:, :, 0] = a
    return img


@pytest.fixture(scope="module")
def habits():
    return expert_habits(volunteer(13).bmi, seed=3, scan_duration_s=30.0)


def test_outputs_are_the_skill_policys(habits):
    expert = ExpertSonographerSystem(habits)
    skill = SkillPolicySystem(_Policy())
    for i in range(skill.num_output_ports()):
        port = skill.get_output_port(i)
        assert expert.HasOutputPort(port.get_name()), port.get_name()
        assert expert.GetOutputPort(port.get_name()).size() == port.size()
    assert expert.GetOutputPort("expert_phase").size() == 1
    for name in ("labels", "probe_pose_S", "controller_phase", "image_age_s"):
        assert expert.HasInputPort(name)


def _run_alone(expert, labels, phase_in, pose=None, t_end=1.0):
    ctx = expert.CreateDefaultContext()
    expert.GetInputPort("labels").FixValue(ctx, AbstractValue.Make(labels))
    expert.GetInputPort("controller_phase").FixValue(ctx, [float(phase_in)])
    if pose is not None:
        expert.GetInputPort("probe_pose_S").FixValue(ctx, pose)
    sim = Simulator(expert, ctx)
    sim.AdvanceTo(t_end)
    return sim.get_context()


def test_the_system_runs_the_data_sets_strategy_step(habits):
    h = replace(habits, short_axis=False)
    expert = ExpertSonographerSystem(h, period_s=0.1, offset_s=0.004, seed=5)
    ctx = _run_alone(expert, _labels(), phase_in=2, t_end=1.25)  # ticks at 0.004 .. 1.204
    # The same step function by hand, with the jitter streams the system documents.
    s = initial_state(h)
    view = view_stats(np.asarray(_labels().data)[:, :, 0], np.asarray(KIDNEY_LABELS))
    for k in range(13):
        s = strategy_step(s, view, k, True, h, 0.1, np.random.default_rng([5, k]))
    got = expert.strategy_state(ctx)
    assert got.phase == s.phase == Phase.LONG_AXIS  # 3 frames seeing the kidney, then turning
    assert np.allclose(got.to_vector(), s.to_vector())
    q = expert.GetOutputPort("q_SP_target").Eval(ctx)
    assert np.allclose(q, s.q_SP) or np.allclose(q, -s.q_SP)
    assert expert.GetOutputPort("wrench_target").Eval(ctx)[2] == pytest.approx(h.f_base)
    assert expert.GetOutputPort("valid").Eval(ctx)[0] == 1.0
    assert expert.GetOutputPort("image_stamp_s").Eval(ctx)[0] == pytest.approx(1.204)


def test_it_aligns_until_the_controller_scans_and_starts_where_the_probe_is(habits):
    expert = ExpertSonographerSystem(habits)
    ctx = _run_alone(expert, _labels(), phase_in=1, t_end=1.0)  # ALIGN
    s = expert.strategy_state(ctx)
    assert s.phase == Phase.ALIGN and s.t_phase == 0
    assert np.allclose(expert.GetOutputPort("q_SP_target").Eval(ctx), [1, 0, 0, 0])
    # SCAN from a turned and tilted probe: the examination starts from the measured angles
    q0 = orientation(0.4, 0.1, -0.05)
    ctx = _run_alone(expert, _labels(kidney=False), phase_in=2,
                     pose=np.concatenate([q0, [0.0, 0, 0.004]]), t_end=0.05)
    s = expert.strategy_state(ctx)
    assert s.phase == Phase.SEARCH and s.fan_centre == pytest.approx(0.1)
    assert s.yaw == pytest.approx(0.4, abs=0.03) and s.rock == pytest.approx(-0.05)
    assert orientation_angles(q0) == pytest.approx((0.4, 0.1, -0.05))
    with pytest.raises(ValueError, match="search_dir"):
        ExpertSonographerSystem(habits, search_dir=0.5)


def test_closed_loop_on_the_ci_station(habits):
    """2.5 s on systems/ci.yaml: approach, a 0.5 s alignment, then the expert's first targets."""
    from drake_us.control import Phase as CtlPhase
    from drake_us.control import SupervisorConfig
    from drake_us.station import MakeScanStation, load_scenario, seed_station_context
    from drake_us.systems.controller import ScanControllerConfig

    scenario = load_scenario("ci")
    builder = DiagramBuilder()
    station = builder.AddSystem(MakeScanStation(scenario))
    station.set_name("station")
    h = expert_habits(volunteer(scenario.volunteer).bmi, seed=0, scan_duration_s=20.0)
    cfg = replace(ScanControllerConfig(), supervisor=SupervisorConfig(align_duration=0.5))
    parts = AddExpertScanController(builder, station, h, controller_config=cfg)
    expert, ctl = parts.expert, parts.controller
    rec = builder.AddSystem(EpisodeRecorder(expert.period_s, 0.002))
    for src, dst in (("probe.pose_S", "probe_pose_S"), ("ultrasound.contact", "contact"),
                     ("ultrasound.labels", "labels")):
        builder.Connect(station.GetOutputPort(src), rec.GetInputPort(dst))
    builder.Connect(ctl.GetOutputPort("phase"), rec.GetInputPort("phase"))
    logs = {name: LogVectorOutput(port, builder, 0.1) for name, port in (
        ("q", expert.GetOutputPort("q_SP_target")), ("w", expert.GetOutputPort("wrench_target")),
        ("expert_phase", expert.GetOutputPort("expert_phase")),
        ("phase", ctl.GetOutputPort("phase")), ("fault", ctl.GetOutputPort("fault")),
        ("pose", station.GetOutputPort("probe.pose_S")),
        ("fz", station.GetOutputPort("ft.wrench_T_true")))}
    diagram = builder.Build()
    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    seed_station_context(diagram, ctx, 0)
    sim.AdvanceTo(2.5)
    L = {k: v.FindLog(ctx).data() for k, v in logs.items()}
    ph, eph = L["phase"][0].round(), L["expert_phase"][0].round()
    scan = ph == CtlPhase.SCAN
    assert scan.any() and not (L["fault"][0] != 0).any()
    # the expert examines only once the controller scans (one image period behind it)
    first = int(np.flatnonzero(scan)[0])
    assert np.all(eph[:first] == Phase.ALIGN) and eph[-1] >= Phase.SEARCH
    # sane targets: unit quaternions starting at the vertical alignment, the search force
    q = L["q"].T
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0)
    examining = eph >= Phase.SEARCH
    i0 = int(np.flatnonzero(examining)[0])
    assert quat_geodesic_deg(q[i0], [1, 0, 0, 0]) < 5.0
    assert L["w"][2, i0] == pytest.approx(h.f_base) and 2.5 <= h.f_base <= h.f_max
    assert np.all(L["w"][[0, 1, 3, 4, 5]] == 0.0)
    assert np.all(np.diff(q[examining], axis=0) ** 2 < 0.01)  # no jumps between frames
    # the controller follows: the probe turns away from vertical under contact, safely
    pose = L["pose"].T
    assert quat_geodesic_deg(pose[-1, :4], [1, 0, 0, 0]) > 2.0
    assert L["fz"][2].max() < 25.0 and L["fz"][2, -1] > 2.0
    # the recorded frames are what the examination scores read
    from drake_us.anatomy import make_patient
    from drake_us.views import EpisodeRun, EpisodeScorer

    run = EpisodeRun(**rec.arrays())
    assert len(run) == 25 and run.scan.sum() >= 10
    assert np.all(run.normal_force_N[run.scan] > 2.0)
    t_log = logs["pose"].FindLog(ctx).sample_times()
    k = int(np.argmin(np.abs(t_log - run.time_s[-1])))  # the logger's sample 2 ms before
    assert abs(t_log[k] - run.time_s[-1]) < 0.005
    assert np.allclose(run.pose_S[-1], L["pose"][:, k], atol=1e-3)
    scores = EpisodeScorer(make_patient(scenario.volunteer)).score(run)
    assert scores.n_scan_frames == run.scan.sum() and 0.0 < scores.coverage < 1.0
