"""Generate synthetic demonstration data sets (the benchmark: 24 volunteers x 5 demonstrations).

``generate_dataset(out, GenerationConfig())`` is seeded and deterministic: the same configuration
gives the same file, byte for byte. The configuration is stored in the file's attributes, so asking
again for a file that already holds that configuration returns at once (the cache).
Volunteers are simulated in parallel worker processes; the parent writes demonstrations through
the atomic ``DatasetWriter`` as they arrive, in a fixed order.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

import drake_us
from drake_us.anatomy import make_patient
from drake_us.anatomy.tissues import KIDNEY_LABELS
from drake_us.cohort import DEMOS_PER_VOLUNTEER, NUM_VOLUNTEERS, check_volunteer_id, volunteer
from drake_us.demos.dataset import FORMAT, DatasetError, DatasetWriter, Demo, DemoDataset
from drake_us.demos.placements import placement_pose_S, sample_placement_values
from drake_us.demos.sonographer import SonographerConfig, SyntheticSonographer
from drake_us.ultrasound import UltrasoundSimulator

GENERATOR_VERSION = 1
#: ``GenerationConfig.start_placements`` values.
START_PLACEMENTS = ("nominal", "random")


@dataclass(frozen=True)
class GenerationConfig:
    """What to generate.

    Attributes:
        seed: master seed; each (volunteer, demo) derives its own stream from it.
        volunteers: volunteer ids (1..24).
        demos: demonstrations per volunteer.
        duration_s: fixed length of every demonstration (s), or None for the protocol's 40-80 s.
        align_s: (min, max) alignment phase (s); None keeps the protocol's 3-5 s.
        start_placements: where each demonstration starts: ``nominal`` (the paper's protocol:
            vertical on the scan site; the benchmark) or ``random`` (a placement drawn like the
            examination benchmark's, ``drake_us.demos.placements.sample_placement_values``:
            yaw ±60°, tilt and rock ±12°, contact point within 20 mm; one per demonstration,
            from ``demo_placement``), so the data hold the search from there.
        fan_centre_s: the sonographer's fan-centring scan (``SonographerConfig.fan_centre_s``,
            s): 0 (default) none, the paper-protocol benchmark's sonographer; 5 the closed-loop
            expert's (``drake_us.systems.expert.EXPERT_FAN_CENTRE_S``).
    """

    seed: int = 0
    volunteers: tuple[int, ...] = tuple(range(1, NUM_VOLUNTEERS + 1))
    demos: int = DEMOS_PER_VOLUNTEER
    duration_s: float | None = None
    align_s: tuple[float, float] | None = None
    start_placements: str = "nominal"
    fan_centre_s: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.fan_centre_s) and 0.0 <= self.fan_centre_s <= 30.0):
            raise ValueError(f"GenerationConfig.fan_centre_s {self.fan_centre_s} outside 0..30 s")
        if self.start_placements not in START_PLACEMENTS:
            raise ValueError(f"GenerationConfig.start_placements {self.start_placements!r}: "
                             f"choose from {', '.join(START_PLACEMENTS)}")
        for v in self.volunteers:
            check_volunteer_id(v, "GenerationConfig.volunteers")
        if len(set(self.volunteers)) != len(self.volunteers):
            raise ValueError(f"GenerationConfig.volunteers has duplicates: {self.volunteers}")
        if self.demos < 1:
            raise ValueError(f"GenerationConfig.demos must be >= 1, got {self.demos}")
        if self.duration_s is not None and not 1.0 <= self.duration_s <= 600.0:
            raise ValueError(f"GenerationConfig.duration_s {self.duration_s} outside 1..600 s")

    def to_json(self) -> str:
        d = asdict(self)
        if d["start_placements"] == "nominal":  # the default keeps the stored key set
            del d["start_placements"]
        if d["fan_centre_s"] == 0.0:
            del d["fan_centre_s"]
        return json.dumps({"generator_version": GENERATOR_VERSION, "code": code_fingerprint(),
                           **d}, sort_keys=True)


def demo_placement(seed: int, volunteer_id: int, demo: int
                   ) -> tuple[float, float, float, float, float]:
    """(yaw, tilt, rock, offset_x, offset_s) (rad, m) of demonstration ``demo`` of a volunteer
    under ``start_placements='random'``: case 1 of ``sample_placement_values`` drawn from the
    stream ``SeedSequence([seed, volunteer, demo, 1])`` (independent of the demonstration's own
    stream and of how many are generated)."""
    s = int(np.random.SeedSequence([seed, volunteer_id, demo, 1]).generate_state(1)[0])
    return sample_placement_values(s, 1)


def code_fingerprint() -> str:
    """SHA-256 of the source that decides the generated data (anatomy, ultrasound, sonographer and
    its strategy, sensors, this module): a changed simulator invalidates a cached data set."""
    import hashlib


    root = Path(drake_us.__file__).parent
    files = sorted([*root.glob("anatomy/*.py"), *root.glob("ultrasound/*.py"),
                    root / "demos/sonographer.py", root / "demos/strategy.py",
                    root / "demos/sensors.py", root / "demos/placements.py",
                    root / "demos/generate.py", root / "data/cohort.csv"])
    h = hashlib.sha256()
    for f in files:
        h.update(f.relative_to(root).as_posix().encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:16]


def _demo_seed(seed: int, volunteer_id: int, demo: int) -> int:
    return int(np.random.SeedSequence([seed, volunteer_id, demo]).generate_state(1)[0])


def simulate_volunteer(volunteer_id: int, config: GenerationConfig) -> list[Demo]:
    """All demonstrations of one volunteer (runs in a worker process)."""

    patient = make_patient(volunteer_id)
    sim = UltrasoundSimulator(patient)
    sono_cfg = SonographerConfig(fan_centre_s=float(config.fan_centre_s))
    if config.align_s is not None:
        sono_cfg = replace(sono_cfg, align_s=tuple(config.align_s))
    sono = SyntheticSonographer(sim, KIDNEY_LABELS, volunteer(volunteer_id).bmi, sono_cfg)
    demos = []
    for d in range(1, config.demos + 1):
        start = None
        values = None
        if config.start_placements == "random":
            values = demo_placement(config.seed, volunteer_id, d)
            start = placement_pose_S(*values, patient.torso_radius_m)
        demo = sono.demonstrate(volunteer_id, d, _demo_seed(config.seed, volunteer_id, d),
                                duration_s=config.duration_s, start_pose_S=start)
        if values is not None:
            demo.attrs["placement"] = np.asarray(values, dtype=np.float64)
        demos.append(demo)
    return demos


def _worker(args: tuple[int, GenerationConfig]) -> list[Demo]:
    import torch  # noqa: F401  (keeps each worker to one BLAS/torch thread below)

    torch.set_num_threads(1)
    return simulate_volunteer(*args)


def is_cached(out: str | os.PathLike, config: GenerationConfig) -> bool:
    """True when ``out`` is a valid data set generated with exactly ``config``."""
    out = Path(out)
    if not out.is_file():
        return False
    try:
        with DemoDataset(out) as ds:
            return ds.attrs.get("generator_config") == config.to_json()
    except DatasetError:
        return False


def _results(config: GenerationConfig, workers: int) -> Iterator[list[Demo]]:
    jobs = [(v, config) for v in config.volunteers]
    if workers <= 1 or len(jobs) == 1:
        for j in jobs:
            yield simulate_volunteer(*j)
        return
    import multiprocessing as mp

    with mp.get_context("spawn").Pool(min(workers, len(jobs))) as pool:
        yield from pool.imap(_worker, jobs)  # ordered: the file is the same for any worker count


def _existing(out: Path) -> tuple[str, bool, bool]:
    """(description, is a drake_us data-set file, written by this generator) of an existing
    ``out``. A file whose root says ``format=drake_us.demos`` counts as a data set even if it is
    otherwise broken; anything else (text, another program's HDF5, a truncated file) does not."""
    import h5py

    if out.is_dir():
        return "a directory", False, False
    try:
        with h5py.File(out, "r") as f:
            fmt = f.attrs.get("format")
            fmt = fmt.decode() if isinstance(fmt, bytes) else fmt
            generated = "generator_config" in f.attrs
    except (OSError, ValueError):
        return "not an HDF5 file", False, False
    if fmt != FORMAT:
        return f"an HDF5 file of another format ({fmt!r})", False, False
    try:
        with DemoDataset(out) as ds:
            sources = sorted({str(ds.info(k)["source"]) for k in ds.keys()})
            what = (f"a data set of {len(ds)} demonstrations (source: "
                    f"{', '.join(sources) or '-'})")
    except DatasetError:
        what = "a damaged data set"
    if generated:
        what += " generated with another configuration"
    return what, True, generated


def generate_dataset(out: str | os.PathLike, config: GenerationConfig | None = None,
                     workers: int | None = None, force: bool = False,
                     progress: bool | Callable[[int], None] = False,
                     replace_generated: bool = False) -> tuple[Path, bool]:
    """Writes the data set of ``config`` to ``out``; returns (path, generated).

    ``generated`` is False when ``out`` already held this configuration (nothing was done).
    Any other existing file at ``out`` is kept: a data set (generated with another
    configuration, or an imported recording) is replaced only with ``force`` (or, for a data
    set this generator wrote, ``replace_generated``: a cache of one's own); a file that is not a
    data set is never replaced. Both raise ``DatasetError`` naming the file and what it holds.
    """
    config = config or GenerationConfig()
    out = Path(out)
    if not force and is_cached(out, config):
        return out, False
    if out.exists():
        what, is_dataset, generated = _existing(out)
        if not is_dataset:
            raise DatasetError(f"{out}: exists and is {what}, not a demonstration data set; "
                               "refusing to replace it (remove it or choose another output)")
        if not (force or (replace_generated and generated)):
            raise DatasetError(f"{out}: exists and holds {what}; --force (force=True) "
                               "replaces it")
    if workers is not None and workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    workers = workers or min(2, os.cpu_count() or 1)
    bar = None
    with DatasetWriter(out, overwrite=True,
                       attrs={"generator_config": config.to_json(), "source": "synthetic"}) as w:
        if progress is True:
            from tqdm import tqdm

            bar = tqdm(total=len(config.volunteers) * config.demos, desc="generate", unit="demo")
        for demos in _results(config, workers):
            for d in demos:
                w.add(d)
                if bar is not None:
                    bar.update(1)
                    bar.set_postfix(volunteer=d.volunteer, frames=len(d))
                elif callable(progress):
                    progress(1)
    if bar is not None:
        bar.close()
    return out, True
