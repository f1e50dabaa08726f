"""Package data: robot models, scenario files and the shipped skill model.

The folder is installed with the package (wheel or editable) and found through
``importlib.resources``, never through the checkout's layout:

- ``package.xml``: makes this folder the Drake package ``drake_us``, so the models are
  ``package://drake_us/urdf/<file>`` (``drake_us.arm.add_package_paths`` registers it);
- ``urdf/``: the iiwa 14, the probe holder (probe, F/T sensor, IMU) and the bed;
- ``scenarios/``: ``sim.yaml``, ``ci.yaml``, ``hardware.yaml``;
- ``skills/default/``: the shipped skill model, the paper's image-only GMM trained with the
  evaluation's recipe (``drake_us.skills.SkillModel.load``);
- ``skills/examination/``: the shipped examination skill, the project's best skill on the
  examination benchmark (docs/examination.md); ``sim.yaml``'s ``skill.model``.

In the repository these are links to their sources, ``models/urdf/``, ``systems/`` and
``models/skills/``.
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


#: The shipped skill models by name (``shipped_model_dir``; a scenario's ``skill.model`` and
#: ``--model`` accept these names).
SHIPPED_MODELS = ("default", "examination")


def shipped_model_dir(name: str) -> Path:
    """The directory of the shipped skill model ``name`` (one of ``SHIPPED_MODELS``)."""
    if name not in SHIPPED_MODELS:
        raise ResourceError(f"shipped skill model {name!r}: choose from "
                            f"{', '.join(SHIPPED_MODELS)}")
    return _existing(resource_dir() / "skills" / name, f"shipped skill model {name!r}")


def default_model_dir() -> Path:
    """The shipped skill model's directory (the paper's image-only GMM)."""
    return shipped_model_dir("default")


def examination_model_dir() -> Path:
    """The shipped examination skill's directory (docs/examination.md)."""
    return shipped_model_dir("examination")
