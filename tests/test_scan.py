"""The closed-loop scan (sims/run_scan.py): a 5-second headless run on systems/ci.yaml with a tiny
model trained here, its outputs, and the command line's one-line errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import h5py
import numpy as np
import pytest

from drake_us.scan.run import ScanOptions, main, run_scan, summary

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def tiny_scan_model(tmp_path_factory):
    """A tiny skill model trained on one generated 10 s demonstration of volunteer 13."""
    from drake_us.demos.generate import GenerationConfig, generate_dataset
    from drake_us.skills.mae import MaeConfig
    from drake_us.skills.pipeline import fit_skill_model, load_split_arrays
    from drake_us.skills.training import MaeTrainConfig

    root = tmp_path_factory.mktemp("scan_model")
    data, _ = generate_dataset(root / "demos.h5", GenerationConfig(
        volunteers=(13,), demos=1, duration_s=10, align_s=(1, 1.5)), workers=1)
    d = load_split_arrays(data, "intra-patient", "train")
    tiny = MaeConfig(embed_dim=16, depth=1, num_heads=2, decoder_dim=16, decoder_depth=1,
                     decoder_heads=2)
    model = fit_skill_model(d.images, d.w, d.episode, mae_config=tiny,
                            mae_train=MaeTrainConfig(epochs=1, batch_size=50),
                            policy_kwargs={"n_components": 3, "n_init": 1}, train_mc=False,
                            bic_ks=(), progress=False)
    model.save(root / "model")
    return root / "model", data


@pytest.fixture(scope="session")
def ci_run(tiny_scan_model, tmp_path_factory):
    model, data = tiny_scan_model
    out = tmp_path_factory.mktemp("scan_run")
    opts = ScanOptions(volunteer=13, duration_s=2.0, align_s=1.0, scenario="ci",
                       model_dir=model, out_dir=out, headless=True, demos_data=data,
                       progress=False)
    return run_scan(opts)


def test_closed_loop_phases_and_safety(ci_run):
    m = ci_run.metrics
    order = [(e["from"], e["to"]) for e in ci_run.events]
    assert order == [("APPROACH", "ALIGN"), ("ALIGN", "SCAN"), ("SCAN", "RETRACT"),
                     ("RETRACT", "DONE")]
    assert m["finished"] and m["faults"] == []
    assert 4.0 <= m["sim_time_s"] <= 6.0
    assert m["max_force_N"] < m["force_limit_N"] and m["max_force_below_limit"]
    assert m["contact_fraction"] > 0.95
    assert m["scan_frames"] == pytest.approx(20, abs=1)
    assert m["force_rmse_N"] < 1.0 and m["orientation_rmse_deg"] < 5.0
    assert m["mpc_failures"] == 0
    assert 0.0 <= m["adapted_fraction"] <= 1.0 and 0.0 <= m["kidney_visible_fraction"] <= 1.0
    dd = m["distribution_distance"]
    assert dd["n_demos"] == 1 and np.isfinite(dd["energy_distance"])
    assert m["policy_fps"] > 0 and m["realtime_factor"] > 0
    # The examination's ground-truth scores: the nominal view cuts the kidney along its long
    # axis, so the plane covers part of it and is no short-axis view.
    v = m["views"]
    assert 0.01 < v["coverage"] < 1.0 and v["short_axis_acquired"] is False
    assert isinstance(v["long_axis_acquired"], bool) and v["long_axis_longest_hold_s"] >= 0
    assert "force RMSE" in summary(ci_run) and "examination: long axis" in summary(ci_run)


def test_closed_loop_outputs(ci_run):
    out = ci_run.out_dir
    for name in ("timeseries.h5", "frames.mp4", "force.png", "orientation.png", "metrics.json",
                 "events.json"):
        assert (out / name).stat().st_size > 0, name
    m = json.loads((out / "metrics.json").read_text())
    assert m["volunteer"] == 13 and m["force_rmse_N"] == pytest.approx(
        ci_run.metrics["force_rmse_N"])
    with h5py.File(out / "timeseries.h5") as f:
        c = f["control"]
        n = c["time"].shape[0]
        assert n > 400 and c["q"].shape == (n, 7) and c["quat"].shape == (n, 4)
        assert c["wrench"].shape == (n, 6) and c["target_fz"].shape == (n,)
        assert c["target_quat"].shape == (n, 4) and c["stable"].shape == (n,)
        phases = set(np.round(c["phase"][:]).astype(int))
        assert {0, 1, 2, 3} <= phases
        assert np.all(np.diff(c["time"][:]) > 0)
        assert json.loads(c["diagnostics"].attrs["columns"])[0] == "status"
        assert f["frames"]["kidney_fraction"].shape[0] > 30
        assert f.attrs["volunteer"] == 13
    cap = cv2.VideoCapture(str(out / "frames.mp4"))
    frames = 0
    while True:
        ok, img = cap.read()
        if not ok:
            break
        frames += 1
        assert img.shape[:2] == (224, 224)
    assert frames == pytest.approx(len(h5py.File(out / "timeseries.h5")["frames"]["time"]),
                                   abs=1)


def test_a_finished_run_keeps_its_outputs_when_the_demonstrations_fail(tiny_scan_model,
                                                                       tmp_path, monkeypatch):
    """The demonstrations pass the check before the run and go bad during it: the distance is
    skipped with a note; every output of the finished run is written."""
    import drake_us.scan.run as run_mod
    from drake_us.demos.dataset import DatasetError

    model, data = tiny_scan_model
    real, calls = run_mod.demo_w, []

    def flaky(*args, **kwargs):
        calls.append(args)
        if len(calls) > 1:
            raise DatasetError(f"{data}: not a readable HDF5 file (truncated or corrupted?)")
        return real(*args, **kwargs)

    monkeypatch.setattr(run_mod, "demo_w", flaky)
    out = tmp_path / "run"
    res = run_scan(ScanOptions(volunteer=13, duration_s=0.5, align_s=0.5, scenario="ci",
                               model_dir=model, out_dir=out, headless=True, demos_data=data,
                               video=False, progress=False))
    assert len(calls) == 2 and res.metrics["distribution_distance"] is None
    assert any(n.startswith("distribution distance failed: DatasetError") for n in res.notes)
    for name in ("timeseries.h5", "force.png", "orientation.png", "metrics.json", "events.json"):
        assert (out / name).stat().st_size > 0, name
    assert json.loads((out / "metrics.json").read_text())["notes"] == res.notes


def _err(capsys, argv):
    rc = main(argv)
    err = capsys.readouterr().err.strip()
    return rc, err


@pytest.mark.parametrize("volunteer", ["0", "25"])
def test_bad_volunteer_is_one_line(capsys, tmp_path, volunteer):
    rc, err = _err(capsys, ["--volunteer", volunteer, "--model", str(tmp_path)])
    assert rc == 2 and len(err.splitlines()) == 1 and "volunteer" in err and volunteer in err


def test_missing_model_and_bad_scenario_are_one_line(capsys, tmp_path):
    rc, err = _err(capsys, ["--model", str(tmp_path / "nope")])
    assert rc == 2 and len(err.splitlines()) == 1 and "nope" in err
    bad = tmp_path / "bad.yaml"
    bad.write_text("volunteer: [1\n  plant_config: {\n")
    rc, err = _err(capsys, ["--model", str(tmp_path), "--scenario", str(bad)])
    assert rc == 2 and len(err.splitlines()) == 1 and "bad.yaml" in err
    rc, err = _err(capsys, ["--model", str(tmp_path), "--scenario", "ci",
                            "--set", "patient.resolution_hint_m=1.0"])
    assert rc == 2 and len(err.splitlines()) == 1 and "resolution_hint_m" in err
    rc, err = _err(capsys, ["--model", str(tmp_path), "--duration", "-1"])
    assert rc == 2 and "--duration" in err
    # A directory that is not a model: the model loader's reason, one line.
    rc, err = _err(capsys, ["--model", str(tmp_path), "--scenario", "ci"])
    assert rc == 2 and len(err.splitlines()) == 1 and "--model" in err


def test_script_runs_from_the_repo_root(tmp_path):
    r = subprocess.run([sys.executable, "sims/run_scan.py", "--volunteer", "0"], cwd=REPO,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and r.stderr.strip().startswith("run_scan.py: error:")


def test_composition_into_another_diagram(tiny_scan_model):
    """docs/scan.md's example: the helper in a diagram of one's own, the scan ended through the
    controller's exported ``stop`` input (no scan duration)."""
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import LogVectorOutput

    from drake_us.control import Phase
    from drake_us.station import MakeScanStation, load_scenario, seed_station_context
    from drake_us.systems.scan import AddSkillScanController

    scenario = load_scenario("ci", overrides=[
        "volunteer=7", "controller.supervisor.align_duration=0.5",
        "controller.supervisor.scan_duration=null", f"skill.model={tiny_scan_model[0]}"])
    builder = DiagramBuilder()
    station = builder.AddSystem(MakeScanStation(scenario))
    skill = AddSkillScanController(builder, station, scenario=scenario, prefix="a_")
    assert skill.controller.get_name() == "a_scan_controller" and skill.measured_w is None
    builder.ExportInput(skill.controller.GetInputPort("stop"), "stop")
    phase_log = LogVectorOutput(skill.controller.GetOutputPort("phase"), builder, 0.1)
    diagram = builder.Build()
    sim = Simulator(diagram)
    context = sim.get_mutable_context()
    seed_station_context(diagram, context, scenario.random_seed)
    diagram.GetInputPort("stop").FixValue(context, [0.0])
    sim.AdvanceTo(1.5)
    assert skill.controller.phase(skill.controller.GetMyContextFromRoot(context)) == Phase.SCAN
    diagram.GetInputPort("stop").FixValue(context, [1.0])
    sim.AdvanceTo(2.5)
    phases = [Phase(int(p)) for p in phase_log.FindLog(context).data()[0]]
    assert phases[-1] in (Phase.RETRACT, Phase.DONE) and Phase.SCAN in phases
    assert skill.controller.events[-1].message in ("stop requested", "clear of the patient",
                                                   "retract timeout")


def test_placement_spec_parses_seeded_and_explicit_placements():
    from drake_us.scan.run import ScanError, placement_overrides
    from drake_us.station.patient import sample_placement_values

    assert placement_overrides(None) == []
    seeded = placement_overrides("case=3,seed=2")
    assert seeded[0] == f"placement.yaw_rad={sample_placement_values(2, 3)[0]!r}"
    assert placement_overrides("case=0") == [f"placement.{k}=0.0" for k in (
        "yaw_rad", "tilt_rad", "rock_rad", "offset_x_m", "offset_s_m")]
    explicit = placement_overrides("yaw=30,x=5")
    assert "placement.yaw_rad=0.5235987755982988" in explicit
    assert "placement.offset_x_m=0.005" in explicit
    for bad in ("yaw=abc", "case=1.5", "spin=3", "case=1,yaw=2", "yaw=nan"):
        with pytest.raises(ScanError, match="--placement"):
            placement_overrides(bad)


def test_hold_still_from_a_placement_keeps_its_orientation(tmp_path):
    """The baseline policy and the placement path end to end: the probe starts at the seeded
    placement, approaches, and holds that orientation at 10 N (not vertical)."""
    from drake_us.scan.run import placement_overrides

    r = run_scan(ScanOptions(volunteer=13, duration_s=1.0, scenario="ci", out_dir=tmp_path,
                             headless=True, meshcat=False, video=False, progress=False,
                             policy="hold", placement=placement_overrides("case=3,seed=0")))
    m = r.metrics
    assert m["finished"] and not m["faults"] and m["policy"] == "hold"
    assert abs(m["placement"]["yaw_rad"]) > 0.1
    with h5py.File(r.files["timeseries"]) as f:
        q = np.asarray(f["control"]["quat"])
    angle = np.degrees(2 * np.arccos(np.minimum(1.0, np.abs(q[:, 0]))))
    assert angle.min() > 20.0  # it never went back to vertical
