"""Package data: robot models, scenario files and the shipped skill model.

The folder is installed with the package (wheel or editable) and found through
``importlib.resources``, never through the checkout's layout:

- ``package.xml``: makes this folder the Drake package ``drake_us``, so the models are
  ``package://drake_us/urdf/<file>`` (``drake_us.arm.add_package_paths`` registers it);
- ``urdf/``: the iiwa 14, the probe holder (probe, F/T sensor, IMU) and the bed;
- ``scenarios/``: ``sim.yaml``, ``ci.yaml``, ``hardware.yaml``;
- ``skills/default/``: the shipped skill model (``drake_us.skills.SkillModel.load``).

In the repository these are links to their sources, ``models/urdf/``, ``systems/`` and
``models/skills/default/``.
"""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path

#: The Drake package name of our model files (``package://drake_us/...``).
PACKAGE_NAME = "drake_us"


class ResourceError(FileNotFoundError):
    """A packaged file is missing (a broken install); the message names it."""


def resource_dir() -> Path:
    """The installed resource folder (a real directory: Drake's parser needs files)."""
    root = files(__name__)
    path = Path(str(root))
    if not path.is_dir():
        raise ResourceError(f"drake_us resources at {root} are not a directory (is the package "
                            "installed from a zip? install it unzipped)")
    return path


def _existing(path: Path, what: str) -> Path:
    if not path.exists():
        raise ResourceError(f"{what} {path} is missing from the installed package")
    return path


def package_xml() -> Path:
    """The ``package.xml`` that makes ``resource_dir()`` the Drake package ``drake_us``."""
    return _existing(resource_dir() / "package.xml", "package.xml")


def model_url(name: str) -> str:
    """``package://drake_us/urdf/<name>`` (resolve it with a parser from ``drake_us.arm``)."""
    _existing(resource_dir() / "urdf" / name, "model file")
    return f"package://{PACKAGE_NAME}/urdf/{name}"


def model_path(name: str) -> Path:
    """The installed path of model file ``name`` (``iiwa14.urdf``, ``probe_holder.urdf``, ...)."""
    return _existing(resource_dir() / "urdf" / name, "model file")


def scenario_dir() -> Path:
    """The folder of the shipped scenario files."""
    return _existing(resource_dir() / "scenarios", "scenario folder")


def scenario_names() -> list[str]:
    """Names of the shipped scenarios (``["ci", "hardware", "sim"]``)."""
    return sorted(p.stem for p in scenario_dir().glob("*.yaml"))


def default_model_dir() -> Path:
    """The shipped skill model's directory."""
    return _existing(resource_dir() / "skills" / "default", "shipped skill model")
