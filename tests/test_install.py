"""The package works installed: a wheel in a fresh virtual environment, run from another
directory (no checkout on the path), by the command line and by another project's diagram.

The fresh environment gets its third-party packages (drake, torch, ...) from the test's own
environment through a path file, so nothing is downloaded; drake_us itself comes only from the
wheel. Slow (builds a wheel, simulates a few seconds twice): marked ``slow``.
"""

from __future__ import annotations

import os
import subprocess
import sys
import sysconfig
import venv
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    base = tmp_path_factory.mktemp("install")
    wheels = base / "wheels"
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                        "-q", "-w", str(wheels), str(REPO)], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    (wheel,) = wheels.glob("drake_us-*.whl")
    env_dir = base / "venv"
    venv.EnvBuilder(with_pip=False).create(env_dir)
    py = env_dir / "bin" / "python"
    site = Path(subprocess.check_output(
        [py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], text=True).strip())
    # third-party packages from this environment (its own .pth files, incl. the editable
    # drake_us finder, are not processed for a path added this way)
    (site / "deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    r = subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "--no-deps",
                        "-q", str(wheel)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    work = base / "elsewhere"
    work.mkdir()
    env = {**os.environ, "DRAKE_ALLOW_NETWORK": "lcm:meshcat", "MPLBACKEND": "Agg",
           "PYTHONPATH": ""}
    return {"wheel": wheel, "python": py, "bin": env_dir / "bin", "cwd": work, "env": env}


def test_wheel_carries_models_scenarios_and_the_shipped_model(installed):
    names = set(zipfile.ZipFile(installed["wheel"]).namelist())
    for f in ("drake_us/resources/package.xml", "drake_us/resources/urdf/iiwa14.urdf",
              "drake_us/resources/urdf/probe_holder.urdf", "drake_us/resources/urdf/bed.urdf",
              "drake_us/resources/urdf/probe_face.obj", "drake_us/resources/scenarios/sim.yaml",
              "drake_us/resources/scenarios/ci.yaml", "drake_us/resources/scenarios/hardware.yaml",
              "drake_us/resources/skills/default/manifest.json"):
        assert f in names, f
    r = subprocess.run([installed["python"], "-c",
                        "import drake_us, drake_us.resources as r; print(drake_us.__file__); "
                        "print(r.resource_dir())"], capture_output=True, text=True,
                       cwd=installed["cwd"], env=installed["env"], timeout=120)
    assert r.returncode == 0, r.stderr
    assert str(REPO) not in r.stdout and "site-packages" in r.stdout  # not the checkout


def test_installed_cli_scans_from_another_directory(installed):
    out = installed["cwd"] / "run"
    r = subprocess.run([installed["bin"] / "drake-us", "scan", "--volunteer", "13", "--headless",
                        "--duration", "2", "--quiet", "--out", str(out)],
                       capture_output=True, text=True, cwd=installed["cwd"], env=installed["env"],
                       timeout=900)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "finished" in r.stdout and "faults: none" in r.stdout
    for f in ("metrics.json", "timeseries.h5", "frames.mp4", "meshcat.html"):
        assert (out / f).is_file(), f


def test_installed_package_composes_into_another_diagram(installed):
    script = REPO / "tests" / "install" / "compose.py"
    r = subprocess.run([installed["python"], str(script), "2.0"], capture_output=True, text=True,
                       cwd=installed["cwd"], env=installed["env"], timeout=900)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "composition ok" in r.stdout and "phase=" in r.stdout
