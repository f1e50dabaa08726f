"""Bad input (issue 16, part B; docs/reliability.md "Bad input"): every hostile input a new user
tried gets one clear line and exit code 2, nothing is lost or half-written, values outside their
physical range are refused where they enter, and the hardware links stay on their interface.

One test per finding; findings that share a cause are parametrised."""

from __future__ import annotations

import importlib.util
import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from drake_us import checks
from drake_us.checks import InputError, check_range, check_wrench, describe_error
from drake_us.cli import main
from drake_us.demos.dataset import (
    DatasetError,
    DatasetWriter,
    DemoDataset,
    lock_path,
    write_dataset,
)
from drake_us.demos.generate import GenerationConfig, generate_dataset
from tests.test_dataset import make_demo
from tests.test_importer import write_log, write_video

REPO = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(REPO), "DRAKE_ALLOW_NETWORK": "lcm:meshcat",
       "MPLBACKEND": "Agg"}


def _cli(capsys, argv: list[str]) -> tuple[int, str]:
    rc = main(argv)
    err = capsys.readouterr().err.strip()
    return rc, err


def _one_line_error(rc: int, err: str, command: str, *needles: str) -> None:
    assert rc == 2, err
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert err.startswith(f"drake-us {command}: error:"), err
    for n in needles:
        assert n in err, (n, err)


def _leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))


# ------------------------------------------------------------------------- the shared checks


@pytest.mark.parametrize("value, ok", [
    (5.0, True), (0.0, False), (-1.0, False), (math.nan, False), (math.inf, False),
    (1e9, False), ("5", False), (True, False), (np.float32(3.0), True),
])
def test_check_range_refuses_nan_inf_and_out_of_range(value, ok):
    if ok:
        assert check_range(value, "--x", 0.0, 10.0, lo_open=True) == float(value)
    else:
        with pytest.raises(InputError, match=r"^--x must be"):
            check_range(value, "--x", 0.0, 10.0, lo_open=True)


def test_check_range_allows_inf_only_when_asked():
    assert check_range(math.inf, "--d", 0.0, lo_open=True, allow_inf=True) == math.inf
    with pytest.raises(InputError, match="got nan"):
        check_range(math.nan, "--d", 0.0, lo_open=True, allow_inf=True)
    with pytest.raises(InputError, match="got -inf"):
        check_range(-math.inf, "--d", 0.0, allow_inf=True)


def test_check_wrench_names_row_and_component():
    w = np.zeros((4, 6))
    w[2, 2] = 1e300
    with pytest.raises(InputError, match=r"f\.h5, index 2, fz: 1e\+300 N is beyond"):
        check_wrench(w, "f.h5")
    w[2, 2] = 0.0
    w[1, 4] = math.nan
    with pytest.raises(InputError, match=r"index 1, ty: non-finite"):
        check_wrench(w, "f.h5")
    assert check_wrench(np.full(6, 100.0), "ok").shape == (6,)


@pytest.mark.parametrize("exc, expected", [
    (PermissionError(13, "Permission denied", "/ro/x.h5"), "/ro/x.h5: permission denied"),
    (IsADirectoryError(21, "Is a directory", "out"), "out: is a directory"),
    (FileNotFoundError(2, "No such file or directory", "a", None, "b"), "a -> b: no such file"),
    (UnicodeDecodeError("utf-8", b"\xff", 0, 1, "invalid start byte"),
     "not UTF-8 text (invalid start byte at byte 0)"),
])
def test_describe_error_is_one_line_naming_the_file(exc, expected):
    assert describe_error(exc).startswith(expected)


# ------------------------------------------------------------------------- data loss


@pytest.mark.parametrize("kind", ["imported data set", "text file", "other hdf5", "directory"])
def test_generate_keeps_an_existing_file_without_force(tmp_path, capsys, kind):
    out = tmp_path / "existing.h5"
    if kind == "imported data set":
        d = make_demo(13, 1)
        d.source = "import"
        write_dataset(out, [d])
    elif kind == "text file":
        out.write_text("my notes\n")
    elif kind == "other hdf5":
        with h5py.File(out, "w") as f:
            f["x"] = np.arange(3)
    else:
        out.mkdir()
    before = None if out.is_dir() else out.read_bytes()
    rc, err = _cli(capsys, ["dataset", "generate", "--out", str(out), "--volunteers", "1",
                            "--demos", "1", "--duration", "1"])
    _one_line_error(rc, err, "dataset", "existing.h5")
    assert ("--force" in err) == (kind == "imported data set"), err
    # --force may replace a data set, never a file that is not one.
    if kind != "imported data set":
        rc, err = _cli(capsys, ["dataset", "generate", "--out", str(out), "--volunteers", "1",
                                "--demos", "1", "--duration", "1", "--force"])
        _one_line_error(rc, err, "dataset", "refusing to replace")
    assert out.is_dir() or out.read_bytes() == before
    assert _leftovers(tmp_path) == []


def test_generate_force_replaces_a_data_set_and_cache_replaces_its_own(tmp_path):
    out = tmp_path / "d.h5"
    d = make_demo(13, 1)
    d.source = "import"
    write_dataset(out, [d])
    cfg = GenerationConfig(volunteers=(13,), demos=1, duration_s=1.0, align_s=(0.5, 0.5))
    with pytest.raises(DatasetError, match="force"):
        generate_dataset(out, cfg, workers=1, replace_generated=True)  # not generated: kept
    path, generated = generate_dataset(out, cfg, workers=1, force=True)
    assert generated
    with DemoDataset(path) as ds:
        assert ds.keys() == [(13, 1)] and ds.info((13, 1))["source"] == "synthetic"
    other = GenerationConfig(volunteers=(13,), demos=1, duration_s=1.5, align_s=(0.5, 0.5))
    with pytest.raises(DatasetError, match="generated with another configuration"):
        generate_dataset(out, other, workers=1)
    assert generate_dataset(out, other, workers=1, replace_generated=True)[1]


_HOLD_SCRIPT = """
import sys, time
from drake_us.demos.dataset import DatasetWriter
from tests.test_dataset import make_demo
path, demo, hold = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
with DatasetWriter(path, mode="a") as w:
    print("locked", flush=True)
    w.add(make_demo(5, demo))
    time.sleep(hold)
print("appended", flush=True)
"""


def _hold(path: Path, demo: int, hold_s: float) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", _HOLD_SCRIPT, str(path), str(demo),
                             str(hold_s)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=ENV, cwd=REPO)


def test_concurrent_appends_are_serialised_by_the_lock(tmp_path):
    out = tmp_path / "same.h5"
    write_dataset(out, [make_demo(5, 1)])
    first = _hold(out, 2, 1.5)
    assert first.stdout.readline().strip() == "locked"
    assert lock_path(out).exists()
    second = _hold(out, 3, 0.0)  # starts while the first holds the lock: waits for it
    for p in (first, second):
        stdout, stderr = p.communicate(timeout=120)
        assert p.returncode == 0, stderr
    with DemoDataset(out) as ds:
        assert ds.keys() == [(5, 1), (5, 2), (5, 3)]  # both appends landed
    assert _leftovers(tmp_path) == []  # no lock, no temporary file


def test_a_writer_that_cannot_get_the_lock_fails_clearly(tmp_path):
    out = tmp_path / "same.h5"
    write_dataset(out, [make_demo(5, 1)])
    holder = _hold(out, 2, 3.0)
    try:
        assert holder.stdout.readline().strip() == "locked"
        before = out.read_bytes()
        with pytest.raises(DatasetError, match="another process is writing this file"):
            DatasetWriter(out, mode="a", lock_timeout_s=0.2)
        assert out.read_bytes() == before
    finally:
        holder.communicate(timeout=60)
    with DemoDataset(out) as ds:
        assert ds.keys() == [(5, 1), (5, 2)]


def test_concurrent_cli_imports_into_one_file_keep_both(tmp_path):
    vid, out = tmp_path / "v.avi", tmp_path / "same.h5"
    write_video(vid, 24)
    procs = []
    for demo in (1, 2):
        log = tmp_path / f"l{demo}.txt"
        write_log(log, 12)
        procs.append(subprocess.Popen(
            [sys.executable, "-m", "drake_us.cli", "dataset", "import", "--video", str(vid),
             "--log", str(log), "--crop", "40,30,200,150", "--volunteer", "4", "--demo",
             str(demo), "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
            text=True, env=ENV, cwd=REPO))
    for p in procs:
        _, stderr = p.communicate(timeout=180)
        assert p.returncode == 0, stderr
    with DemoDataset(out) as ds:
        assert ds.keys() == [(4, 1), (4, 2)]
    assert _leftovers(tmp_path) == []


def test_sigterm_during_import_leaves_no_temporary_file(tmp_path):
    vid, log, out = tmp_path / "v.avi", tmp_path / "l.txt", tmp_path / "d.h5"
    write_video(vid, 24)
    write_log(log, 12)
    write_dataset(out, [make_demo(4, 1)])
    before = out.read_bytes()
    # The real `drake-us dataset import`, held inside the writer (the temporary file exists).
    script = textwrap.dedent("""
        import sys, time
        from drake_us.demos.dataset import DatasetWriter
        add = DatasetWriter.add
        def slow_add(self, demo):
            add(self, demo)
            print("writing", flush=True)
            time.sleep(60)
        DatasetWriter.add = slow_add
        from drake_us.cli import main
        sys.exit(main(sys.argv[1:]))
    """)
    p = subprocess.Popen(
        [sys.executable, "-c", script, "dataset", "import", "--video", str(vid), "--log",
         str(log), "--crop", "40,30,200,150", "--volunteer", "4", "--demo", "2", "--out",
         str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV,
        cwd=REPO)
    assert p.stdout.readline().strip() == "writing"
    assert any(n.endswith(".tmp") for n in _leftovers(tmp_path))
    p.send_signal(signal.SIGTERM)
    p.communicate(timeout=60)
    assert p.returncode == 128 + signal.SIGTERM
    assert _leftovers(tmp_path) == []
    assert out.read_bytes() == before


def test_sigterm_in_library_use_removes_the_temporary_and_restores_the_handler(tmp_path):
    out = tmp_path / "d.h5"
    script = textwrap.dedent("""
        import os, signal, sys
        from drake_us.demos.dataset import DatasetWriter
        from tests.test_dataset import make_demo
        w = DatasetWriter(sys.argv[1])
        w.add(make_demo(3, 1))
        os.kill(os.getpid(), signal.SIGTERM)
    """)
    r = subprocess.run([sys.executable, "-c", script, str(out)], capture_output=True,
                       text=True, env=ENV, cwd=REPO, timeout=120)
    assert r.returncode == 128 + signal.SIGTERM
    assert not out.exists() and _leftovers(tmp_path) == []
    with DatasetWriter(out) as w:
        assert signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL
        w.add(make_demo(3, 1))
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL


def test_a_dead_writers_temporary_is_removed_by_the_next_writer(tmp_path):
    out = tmp_path / "d.h5"
    write_dataset(out, [make_demo(3, 1)])
    dead = tmp_path / f".{out.name}.abcd1234.tmp"  # left by a SIGKILLed writer
    dead.write_bytes(b"partial")
    unrelated = tmp_path / f".{out.name}.x.h5.abcd1234.tmp"  # another target's
    unrelated.write_bytes(b"other")
    with DatasetWriter(out, mode="a") as w:
        w.add(make_demo(3, 2))
    assert not dead.exists() and unrelated.exists()


def test_scan_checks_demos_data_before_simulating(tmp_path, capsys):
    from drake_us.scan.run import main as scan_main

    corrupt = tmp_path / "corrupt.h5"
    corrupt.write_bytes(b"\x89HDF\r\n\x1a\n" + b"\0" * 100)  # a truncated HDF5 file
    nan = tmp_path / "nan.h5"
    write_dataset(nan, [make_demo(13, 1)])
    with h5py.File(nan, "r+") as f:
        f["v13_d1/quat"][2, 0] = np.nan
    for demos, needle in ((corrupt, "not a readable HDF5"), (nan, "non-finite")):
        out = tmp_path / "run"
        rc = scan_main(["--model", str(tmp_path), "--scenario", "ci", "--demos-data",
                        str(demos), "--out", str(out)])
        err = capsys.readouterr().err.strip()
        assert rc == 2 and len(err.splitlines()) == 1 and "--demos-data" in err, err
        assert needle in err and demos.name in err, err
        assert not out.exists()  # refused before anything was built or written


def test_distance_to_demos_never_raises(tmp_path):
    from drake_us.scan.run import _distance_to_demos

    gone = tmp_path / "gone.h5"
    write_dataset(gone, [make_demo(13, 1)])
    gone.write_bytes(b"overwritten meanwhile")  # the file went bad during the run
    notes: list[str] = []
    assert _distance_to_demos(gone, 13, {}, {}, None, notes) is None
    assert len(notes) == 1 and notes[0].startswith("distribution distance failed: DatasetError")


# ------------------------------------------------------------------------- one-line errors


def _nan_quat_file(path: Path) -> Path:
    write_dataset(path, [make_demo(3, 1)])
    with h5py.File(path, "r+") as f:
        f["v03_d1/quat"][1, 2] = np.nan
    return path


def _zero_length_file(path: Path) -> Path:
    with h5py.File(path, "w") as f:
        f.attrs["format"], f.attrs["version"] = "drake_us.demos", 1
        g = f.create_group("v03_d1")
        g.attrs.update({"volunteer": 3, "demo": 1, "rate_hz": 10.0, "source": "import"})
        g["images"] = np.zeros((0, 224, 224), np.uint8)
        for name, width in (("quat", 4), ("wrench", 6)):
            g[name] = np.zeros((0, width))
        g["time"] = np.zeros(0)
    return path


def _attr_file(path: Path, **attrs) -> Path:
    write_dataset(path, [make_demo(3, 1)])
    with h5py.File(path, "r+") as f:
        for k, v in attrs.items():
            if k == "wrench":
                f["v03_d1/wrench"][4, 2] = v
            else:
                f["v03_d1"].attrs[k] = v
    return path


@pytest.mark.parametrize("make, argv, needles", [
    (_nan_quat_file, ["dataset", "plot", "{f}"], ["field 'quat', index 1", "non-finite"]),
    (_zero_length_file, ["dataset", "plot", "{f}"], ["no frames"]),
    (lambda p: write_dataset(p, [make_demo(3, 1)]),
     ["dataset", "plot", "{f}", "--out", "{d}/x.unknownext"], ["unknown image type"]),
    (lambda p: write_dataset(p, [make_demo(3, 1)]),
     ["dataset", "plot", "{f}", "--out", "{d}"], ["is a directory"]),
    (lambda p: write_dataset(p, []), ["dataset", "plot", "{f}"], ["no demonstrations"]),
    (lambda p: p, ["dataset", "info", "{d}"], ["is a directory"]),
    (lambda p: p, ["dataset", "generate", "--volunteers", "5-1", "--out", "{f}"],
     ["range 5-1 is reversed"]),
    (lambda p: p, ["dataset", "generate", "--volunteers", "3,3", "--out", "{f}"], ["twice"]),
    (lambda p: p, ["dataset", "generate", "--out", "{d}"], ["is a directory"]),
    (lambda p: p, ["train", "--data", "{f}", "--out", "{d}/m", "--device", "cuda:7"],
     ["--device cuda:7"]),
    (lambda p: p, ["train", "--data", "{f}", "--out", "{d}/m", "--device", "nonsense"],
     ["not a torch device"]),
    (lambda p: (p.write_text("x"), p)[1], ["train", "--data", "{f}", "--out", "{f}"],
     ["exists and is not a directory"]),
    (lambda p: p, ["train", "--data", "{f}", "--out", "{d}/m", "--lr", "nan"], ["--lr"]),
])
def test_dataset_and_train_errors_are_one_line(tmp_path, capsys, make, argv, needles):
    f = tmp_path / "f.h5"
    make(f)
    rc, err = _cli(capsys, [a.format(f=f, d=tmp_path) for a in argv])
    _one_line_error(rc, err, argv[0], *needles)


@pytest.mark.parametrize("flag, value, needle", [
    ("--tilt-deg", "nan", "--tilt-deg must be a finite number"),
    ("--tilt-deg", "1e6", "--tilt-deg must be in [-90, 90] deg"),
    ("--rock-deg=-inf", None, "--rock-deg must be a finite number"),
    ("--x-mm", "inf", "--x-mm must be a finite number"),
    ("--force", "-50", "--force must be in [0, 50] N"),
    ("--force", "1e9", "--force must be in [0, 50] N"),
    ("--out", "{d}/frame.xyz", "no image writer"),
    ("--out", "{d}", "is a directory"),
])
def test_ultrasound_render_refuses_bad_values(tmp_path, capsys, flag, value, needle):
    argv = ["ultrasound", "render", "--volunteer", "13", "--out", str(tmp_path / "f.png"),
            flag, *([] if value is None else [value.format(d=tmp_path)])]
    rc, err = _cli(capsys, argv)
    _one_line_error(rc, err, "ultrasound", needle)
    assert not (tmp_path / "f.png").exists()


@pytest.mark.parametrize("argv, needle", [
    (["--set", "patient=[1,2]"], "patient: expected a mapping of PatientConfig fields"),
    (["--set", "lcm_buses=5"], "lcm_buses: expected a mapping"),
    (["--set", "ft_sensor.resolution=3"], "ft_sensor.resolution: expected a list"),
    (["--set", "iiwa_driver.control_mode=bogus"], "iiwa_driver.control_mode: 'bogus'"),
    (["--set", "plant_config.time_step=1e-300"], "below the 0.0001 s minimum"),
    (["--duration", "1e9"], "--duration must be in (0, 3600] s"),
    (["--realtime-rate", "-1"], "--realtime-rate must be in [0, 1000]"),
    (["--realtime-rate", "nan"], "--realtime-rate must be a finite number"),
    (["--out", "{d}/afile"], "--out {d}/afile: exists and is not a directory"),
    (["--scenario", "hardware", "--set", "hardware.ft.calibration_path={d}/missing.json"],
     "calibration_path: {d}/missing.json: no such calibration file"),
    (["--scenario", "hardware", "--set",
      "lcm_buses.iiwa.lcm_url=udpm://239.241.129.93:20186?ttl=1"], "ttl=1 sends"),
])
@pytest.mark.parametrize("prog", ["drake-us", "run_scan.py"])
def test_scan_errors_are_one_line_and_leave_no_output(tmp_path, capsys, argv, needle, prog):
    from drake_us.scan.run import main as scan_main

    (tmp_path / "afile").write_text("not a directory")
    out = tmp_path / "run"
    argv = [a.format(d=tmp_path) for a in argv]
    full = ["--model", str(tmp_path), "--scenario", "ci", *(
        [] if "--out" in argv else ["--out", str(out)]), *argv]
    if prog == "drake-us":
        rc, err = _cli(capsys, ["scan", *full])
        _one_line_error(rc, err, "scan", needle.format(d=tmp_path))
    else:
        rc = scan_main(full)
        err = capsys.readouterr().err.strip()
        assert rc == 2 and len(err.splitlines()) == 1 and err.startswith("run_scan.py: error:")
        assert needle.format(d=tmp_path) in err, err
    assert not out.exists()  # nothing built, nothing written: no empty output directory


def test_control_mode_in_a_scenario_file_is_checked_before_the_output_dir(tmp_path, capsys):
    scenario = tmp_path / "mine.yaml"
    scenario.write_text("iiwa_driver: {hand_model_name: '', control_mode: bogus}\n")
    out = tmp_path / "run"
    rc, err = _cli(capsys, ["scan", "--model", str(tmp_path), "--scenario", str(scenario),
                            "--out", str(out)])
    _one_line_error(rc, err, "scan", "mine.yaml", "control_mode")
    assert not out.exists()


def _poses_csv(path: Path, q: np.ndarray, w: np.ndarray) -> Path:
    rows = ["qw,qx,qy,qz,fx,fy,fz,tx,ty,tz"]
    rows += [",".join(repr(float(v)) for v in np.r_[qi, wi]) for qi, wi in zip(q, w)]
    path.write_text("\n".join(rows) + "\n")
    return path


def _calibration_data():
    from drake_us.hardware.gravity import FtCalibration, calibration_poses

    truth = FtCalibration(bias=(0.5, -0.4, 1.1, 0.01, -0.02, 0.005), mass_kg=0.62,
                          com_T=(0.003, -0.002, 0.07))
    q = calibration_poses(40)
    return q, truth.load_wrench(q)


@pytest.mark.parametrize("case, extra, needle", [
    ("good", ["--gravity", "nan"], "--gravity must be a finite number in [9.7, 9.9]"),
    ("good", ["--gravity", "-9.8"], "--gravity must be in [9.7, 9.9]"),
    ("good", ["--min-spread", "nan"], "--min-spread must be a finite number in (0, 1]"),
    ("huge", [], "1e+308 N is beyond the physical range"),
    # --min-spread can no longer switch the identifiability check off: the conditioning is
    # checked whatever it is (the spread of these poses is 1e-16).
    ("collinear", ["--min-spread", "1e-30"], "condition number"),
    ("binary", [], "not a text CSV file"),
    ("good", ["-o", "{d}"], "is a directory"),
])
def test_ft_calibrate_refuses_bad_input(tmp_path, capsys, case, extra, needle):
    from drake_us.geometry import quat_from_axis_angle, quat_multiply

    q, w = _calibration_data()
    csv = tmp_path / "poses.csv"
    if case == "huge":  # the finding: two +-1e308 samples gave a 0.245 kg probe, residual inf
        w = w.copy()
        w[0, 2], w[3, 2] = 1e308, -1e308
    if case == "collinear":  # tilts about one axis only: c along it is not observable
        down = quat_from_axis_angle([1.0, 0, 0], math.pi)
        q = np.array([quat_multiply(quat_from_axis_angle([1, 0, 0], a), down)
                      for a in (-0.6, 0.6)]).repeat(3, axis=0)
        w = _calibration_data()[1][:1].repeat(6, axis=0)
    _poses_csv(csv, q, w)
    if case == "binary":
        csv.write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe\x00garbage")
    out = tmp_path / "cal.json"
    argv = ["ft-calibrate", str(csv), "-o", str(out), *[a.format(d=tmp_path) for a in extra]]
    rc, err = _cli(capsys, argv)
    _one_line_error(rc, err, "ft-calibrate", needle)
    assert not out.exists() and _leftovers(tmp_path) == []


@pytest.mark.parametrize("change, needle", [
    ({"fit": {"residual_rms_force_N": math.inf}}, "residual_rms_force_N"),
    ({"fit": {"condition_number": math.inf}}, "condition_number"),
    ({"fit": {"condition_number": math.nan}}, "condition_number"),
    ({"mass_kg": 1e308}, "mass_kg must be in [0, 5] kg"),
    ({"bias": [0, 0, 1e308, 0, 0, 0]}, "bias"),
    ({"gravity_mps2": 0.5}, "gravity"),
])
def test_calibration_files_out_of_range_are_refused_on_load(tmp_path, change, needle):
    from drake_us.hardware.gravity import CalibrationError, FtCalibration, fit_calibration

    q, w = _calibration_data()
    p = tmp_path / "cal.json"
    fit_calibration(q, w).save(p)
    d = json.loads(p.read_text())
    for k, v in change.items():
        d[k] = {**d[k], **v} if isinstance(v, dict) else v
    p.write_text(json.dumps(d))  # json writes inf/nan as Infinity/NaN, which it reads back
    with pytest.raises(CalibrationError, match=needle.replace("[", r"\[").replace("]", r"\]")):
        FtCalibration.load(p)


@pytest.mark.parametrize("make, needle", [
    (lambda p: _attr_file(p, wrench=1e300), "field 'wrench', index 4, fz: 1e+300 N is beyond"),
    (lambda p: _attr_file(p, rate_hz=-10.0), "field 'rate_hz' must be in (0, 100000] Hz"),
    (lambda p: _attr_file(p, rate_hz=math.nan), "field 'rate_hz' must be a finite number"),
])
def test_dataset_validate_refuses_values_outside_physical_ranges(tmp_path, capsys, make, needle):
    f = tmp_path / "f.h5"
    make(f)
    rc, err = _cli(capsys, ["dataset", "validate", str(f)])
    _one_line_error(rc, err, "dataset", needle)


def test_import_log_with_an_impossible_force_is_refused(tmp_path, capsys):
    vid, log, out = tmp_path / "v.avi", tmp_path / "l.txt", tmp_path / "d.h5"
    write_video(vid, 24)
    write_log(log, 6, lines={3: "0 5.300 1 0 0 0 0.1 -0.2 1e300 0.01 0.02 0.0"})
    rc, err = _cli(capsys, ["dataset", "import", "--video", str(vid), "--log", str(log),
                            "--crop", "40,30,200,150", "--volunteer", "4", "--demo", "1",
                            "--out", str(out)])
    _one_line_error(rc, err, "dataset", "l.txt:5: wrench, fz: 1e+300 N is beyond")
    assert not out.exists()


@pytest.mark.parametrize("exc", [
    PermissionError(13, "Permission denied", "/data/ro/x.h5"),
    IsADirectoryError(21, "Is a directory", "/data/ro/x.h5"),
    UnicodeDecodeError("utf-8", b"\xff", 0, 1, "invalid start byte"),
])
def test_os_and_decode_errors_of_any_command_are_one_line(monkeypatch, capsys, exc):
    """The single place (drake_us.cli.main) turns library and OS errors into one line."""
    import drake_us.cli.dataset as ds_cli

    def boom(args):
        raise exc

    monkeypatch.setattr(ds_cli, "cmd_info", boom)
    rc, err = _cli(capsys, ["dataset", "info", "x.h5"])
    _one_line_error(rc, err, "dataset", describe_error(exc))


def test_a_bug_keeps_its_traceback(monkeypatch):
    import drake_us.cli.dataset as ds_cli

    def bug(args):
        raise ZeroDivisionError("a bug, not a user error")

    monkeypatch.setattr(ds_cli, "cmd_info", bug)
    with pytest.raises(ZeroDivisionError):
        main(["dataset", "info", "x.h5"])


@pytest.mark.skipif(os.geteuid() == 0, reason="root ignores directory permissions")
def test_read_only_output_directory_is_one_line(tmp_path, capsys):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        rc, err = _cli(capsys, ["ultrasound", "render", "--volunteer", "13", "--out",
                                str(ro / "f.png")])
        _one_line_error(rc, err, "ultrasound", "f.png")
        rc, err = _cli(capsys, ["dataset", "generate", "--out", str(ro / "d.h5"),
                                "--volunteers", "1", "--demos", "1", "--duration", "1"])
        _one_line_error(rc, err, "dataset", "not writable")
    finally:
        ro.chmod(0o700)


def _mock_main():
    spec = importlib.util.spec_from_file_location("mock_hardware", REPO / "sims" /
                                                  "mock_hardware.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.main


@pytest.mark.parametrize("argv, needle", [
    (["--duration", "-5"], "--duration must be > 0 s, got -5"),
    (["--duration", "nan"], "--duration must be a number > 0 s, got nan"),
    (["--pause-ft-after", "-1"], "--pause-ft-after must be >= 0 s"),
    (["--calibration", "{d}"], "cannot be read"),
])
def test_mock_hardware_refuses_bad_durations(tmp_path, capsys, argv, needle):
    rc = _mock_main()([a.format(d=tmp_path) for a in argv])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1, err
    assert err.startswith("mock_hardware.py: error:") and needle in err, err


# ------------------------------------------------------------------------- exposure


def test_netft_client_binds_the_interface_towards_the_sensor_never_the_wildcard():
    from drake_us.hardware.config import (
        FtDriverConfig,
        HardwareConfig,
        HardwareConfigError,
        NetFtDriverConfig,
        make_wrench_source,
        validate_hardware_config,
    )
    from drake_us.hardware.netft import NetFtClient

    client = make_wrench_source(FtDriverConfig(netft=NetFtDriverConfig(host="127.0.0.1")),
                                stale_after_s=0.05)
    assert client.local_address[0] == "127.0.0.1"
    with client:
        assert client._sock.getsockname()[0] == "127.0.0.1"
    for wildcard in ("0.0.0.0", "*"):
        bad = HardwareConfig(ft=FtDriverConfig(netft=NetFtDriverConfig(local_host=wildcard)))
        with pytest.raises(HardwareConfigError, match="binds every interface"):
            validate_hardware_config(bad)
    with pytest.raises(ValueError, match="wildcard"):
        NetFtClient("127.0.0.1", local_address=("0.0.0.0", 0))
    with NetFtClient("localhost") as direct:  # the library default: the route's interface
        assert direct._sock.getsockname()[0] == "127.0.0.1"


def test_netft_client_drops_datagrams_from_another_port_of_the_sensor_host():
    import socket

    from drake_us.hardware.netft import MockNetFtServer, NetFtClient, RdtRecord, encode_record

    with MockNetFtServer(lambda t: np.full(6, 1.0), rate_hz=200) as srv:
        with NetFtClient(*srv.address, stale_after_s=2.0) as client:
            end = time.monotonic() + 5.0
            while client.poll() is None and time.monotonic() < end:
                time.sleep(0.01)
            # Same IP as the sensor, another port: a forged record claiming 500 N.
            forged = encode_record(RdtRecord(10**6, 1, 0, (500_000_000,) + (0,) * 5))
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                s.bind(("127.0.0.1", 0))
                for _ in range(5):
                    s.sendto(forged, client._sock.getsockname())
            end = time.monotonic() + 2.0
            while client.counters.foreign < 5 and time.monotonic() < end:
                client.poll()
                time.sleep(0.01)
            assert client.counters.foreign == 5
            assert abs(client.poll().wrench_T[0] - 1.0) < 1e-9


_ROUTES = """Iface\tDestination\tGateway \tFlags\tRefCnt\tUse\tMetric\tMask\t\tMTU\tWindow\tIRTT
eth0\t00000000\t010200C0\t0003\t0\t0\t0\t00000000\t0\t0\t0
eth0\t000200C0\t00000000\t0001\t0\t0\t0\t00FFFFFF\t0\t0\t0
lo\t5D81F1EF\t00000000\t0005\t0\t0\t0\tFFFFFFFF\t0\t0\t0
"""


def test_lcm_scope_checks_ttl_and_the_route_of_the_multicast_group(tmp_path):
    from drake_us.hardware.network import (
        NetworkError,
        check_lcm_scope,
        lcm_multicast_interface,
        lcm_url_ttl,
        parse_udpm_url,
        route_interface,
    )

    table = tmp_path / "route"
    table.write_text(_ROUTES)  # 239.241.129.93/32 pinned to lo, everything else via eth0
    pinned, other = "udpm://239.241.129.93:20186?ttl=0", "udpm://239.255.76.67:7667?ttl=0"
    assert route_interface("239.241.129.93", table) == "lo"
    assert route_interface("192.0.2.7", table) == route_interface("8.8.8.8", table) == "eth0"
    assert lcm_multicast_interface(pinned, table) == "lo"
    assert parse_udpm_url("udpm://") == ("239.255.76.67", 7667, 0)
    assert lcm_url_ttl("memq://") == 0 and lcm_url_ttl("udpm://239.1.2.3:5?ttl=1") == 1
    with pytest.raises(ValueError, match="not a multicast address"):
        parse_udpm_url("udpm://10.0.0.1:7667")
    for scope in ("loopback", "host", "network"):
        assert check_lcm_scope(pinned, scope, "bus", table) is None
    assert check_lcm_scope("memq://", "loopback", "bus", table) is None
    warning = check_lcm_scope(other, "host", "lcm_buses.iiwa", table)
    assert "through eth0" in warning and "ip route add 239.255.76.67/32 dev lo" in warning
    with pytest.raises(NetworkError, match="through eth0"):
        check_lcm_scope(other, "loopback", "lcm_buses.iiwa", table)
    with pytest.raises(NetworkError, match="ttl=1"):
        check_lcm_scope("udpm://239.241.129.93:20186?ttl=1", "host", "bus", table)
    assert check_lcm_scope("udpm://239.241.129.93:20186?ttl=1", "network", "bus", table) is None


def test_hardware_scenario_refuses_lcm_leaving_the_host_and_a_bad_scope():
    from drake_us.station import ScenarioError, load_scenario

    s = load_scenario("hardware")
    assert s.hardware.lcm_scope == "host" and "ttl=0" in s.lcm_buses["iiwa"].lcm_url
    with pytest.raises(ScenarioError, match="ttl=2 sends the arm's LCM traffic off this host"):
        load_scenario("hardware", overrides=["lcm_buses.iiwa.lcm_url=udpm://239.1.2.3:5?ttl=2"])
    remote = load_scenario("hardware", overrides=[
        "lcm_buses.iiwa.lcm_url=udpm://239.1.2.3:5?ttl=1", "hardware.lcm_scope=network"])
    assert remote.hardware.lcm_scope == "network"
    with pytest.raises(ScenarioError, match="lcm_scope"):
        load_scenario("hardware", overrides=["hardware.lcm_scope=everywhere"])


def test_ranges_are_defined_once():
    """Every entry point reads the same limits (docs/reliability.md lists them)."""
    from drake_us.cli import ultrasound
    from drake_us.hardware import gravity

    assert ultrasound.MAX_PROBE_FORCE_N is checks.MAX_PROBE_FORCE_N
    assert gravity.MAX_CALIBRATION_CONDITION is checks.MAX_CALIBRATION_CONDITION
    assert checks.WRENCH_LIMITS[2] == checks.MAX_SENSOR_FORCE_N
