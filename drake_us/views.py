"""Ground-truth view scores of a scan or examination episode, and their aggregation.

Used by ``drake_us.scan`` (``metrics.json`` of every scan) and the examination benchmark
(``drake_us.examination``); it lives below both (layer 3: anatomy, ultrasound, geometry only).

The scores read the simulator's truth (label maps, the anatomy, the true probe pose): they judge
a run and are never an input to a learned policy. Units SI inside; degrees only in reports.

Inputs per episode (``EpisodeRun``), one row per ultrasound frame: time (s), probe pose in the
scan frame S ``(w, x, y, z, px, py, pz)`` (the face centre as the plant has it, i.e. pressed into
the skin: the origin the image is formed from), normal force (N), the 224×224 label map
(``drake_us.anatomy.Tissue`` ids) and the supervisor's phase (``drake_us.control.Phase``).

Definitions (``ScoreConfig`` holds the numbers):

* **kidney fraction** of a frame: kidney pixels (capsule, cortex, medulla, renal sinus) over the
  in-sector, coupled pixels (``drake_us.ultrasound.kidney_fraction``).
* **renal-sinus fraction** of a frame: renal-sinus pixels over kidney pixels (0 without kidney;
  ``drake_us.ultrasound.kidney_view``'s ``sinus_fraction``). A cut through the hilum region shows
  much sinus fat; a tangential cut through the cortex shows none.
* **long-axis view**: a scan-phase frame whose kidney fraction is at least
  ``long_axis_ratio`` (0.9) × the volunteer's long-axis reference at the same force and whose
  renal-sinus fraction is at least ``min_sinus_fraction`` (0.2). The reference is the kidney
  fraction of the frame rendered at ``Patient.kidney_long_axis_pose()`` with the frame's force
  rounded to a ``force_bin_N`` (1 N) bin (``LongAxisReference``; cached per volunteer and bin).
* **short-axis view**: a scan-phase frame whose image plane (the x-z plane of P) is within
  ``short_axis_max_rad`` (20°) of perpendicular to the kidney's long axis, i.e. the angle between
  the plane's normal y_P and the long axis is at most 20°, with the kidney visible (kidney
  fraction ≥ ``visible_fraction``, 0.02).
* **held**: a run of consecutive qualifying frames lasting at least ``hold_s`` (1 s); a run of n
  frames lasts ``t_last − t_first + frame period`` (the period: the median frame spacing), so at
  10 Hz ten frames are 1.0 s. A view is **acquired** when some run is held; its **time to
  acquire** is the first held run's first frame time minus the first scan-phase frame's time.
* **sweep coverage**: the fraction of the kidney's volume (its outer ellipsoid, voxelised on a
  ``voxel_m`` grid in S) within ``slice_half_thickness_m`` (±2 mm) of at least one scan-phase
  image plane with contact (force ≥ ``coverage_min_force_N``, the simulator's full coupling),
  inside the plane's imaged region: the sector between the face arc and the imaging depth, the
  fan's opening angle, and the displayed image's width. Geometric: rib shadows are not removed.

Aggregation (``aggregate``): per policy, rates with Wilson 95 % intervals, means with Student-t
95 % intervals (``bootstrap_interval`` is available for skewed quantities).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from drake_us.anatomy import Patient, Tissue, default_seed, make_patient
from drake_us.geometry import quat_to_matrix
from drake_us.ultrasound import ProbeSpec, UltrasoundSimulator

#: The supervisor's SCAN phase (``drake_us.control.Phase.SCAN``).
SCAN_PHASE = 2
IMAGE_SIZE = 224
#: ``plane_coverage`` treats poses this close to an earlier one as the same plane (m, quaternion
#: entries): 0.1 mm and about 0.01°.
DEDUPE_M = 1e-4
DEDUPE_Q = 1e-4


class ScoreError(ValueError):
    """Bad input to the scores; the message names the array and what is wrong."""


@dataclass(frozen=True)
class ScoreConfig:
    """Thresholds of the scores (SI; see the module docstring)."""

    long_axis_ratio: float = 0.9
    min_sinus_fraction: float = 0.2
    hold_s: float = 1.0
    short_axis_max_rad: float = math.radians(20.0)
    visible_fraction: float = 0.02
    slice_half_thickness_m: float = 0.002
    voxel_m: float = 0.001
    force_bin_N: float = 1.0
    coverage_min_force_N: float = 2.0
    scan_phase: int = SCAN_PHASE

    def __post_init__(self) -> None:
        for k, v in self.__dict__.items():
            if k != "scan_phase" and not (math.isfinite(v) and v >= 0):
                raise ScoreError(f"ScoreConfig: {k} must be finite and >= 0, got {v}")
        for k in ("voxel_m", "force_bin_N", "hold_s"):
            if not getattr(self, k) > 0:
                raise ScoreError(f"ScoreConfig: {k} must be > 0")


@dataclass(frozen=True, eq=False)
class EpisodeRun:
    """The per-frame arrays of one episode (N frames; see the module docstring).

    ``labels`` may be uint8 or int16 (the station's ``ImageLabel16I``).
    """

    time_s: NDArray[np.float64]
    pose_S: NDArray[np.float64]
    normal_force_N: NDArray[np.float64]
    labels: NDArray
    phase: NDArray[np.int64]

    def __post_init__(self) -> None:
        t = np.asarray(self.time_s, dtype=np.float64)
        n = t.shape[0] if t.ndim == 1 else -1
        checks = {
            "time_s": (t, (n,)),
            "pose_S": (np.asarray(self.pose_S, dtype=np.float64), (n, 7)),
            "normal_force_N": (np.asarray(self.normal_force_N, dtype=np.float64), (n,)),
            "phase": (np.asarray(self.phase), (n,)),
            "labels": (np.asarray(self.labels), (n, IMAGE_SIZE, IMAGE_SIZE)),
        }
        for name, (a, shape) in checks.items():
            if n < 0 or a.shape != shape:
                raise ScoreError(f"EpisodeRun.{name}: expected shape {shape if n >= 0 else '[N]'}"
                                 f", got {a.shape}")
            if name != "labels" and not np.all(np.isfinite(a)):
                raise ScoreError(f"EpisodeRun.{name}: contains NaN or inf")
            object.__setattr__(self, name, a)
        if n > 1 and not np.all(np.diff(t) > 0):
            raise ScoreError("EpisodeRun.time_s: frame times must increase")
        norms = np.linalg.norm(self.pose_S[:, :4], axis=1)
        if n and np.any(np.abs(norms - 1.0) > 1e-3):
            raise ScoreError(f"EpisodeRun.pose_S: row {int(np.argmax(np.abs(norms - 1)))} has no "
                             "unit quaternion")
        object.__setattr__(self, "phase", np.round(self.phase).astype(np.int64))

    def __len__(self) -> int:
        return int(self.time_s.shape[0])

    @property
    def scan(self) -> NDArray[np.bool_]:
        return self.phase == SCAN_PHASE


# ------------------------------------------------------------------------------- per frame


def label_counts(labels) -> NDArray[np.int64]:
    """Pixels per tissue label, ``[N, NUM_TISSUES]``, of label maps ``[N, H, W]``."""
    lab = np.asarray(labels)
    if lab.ndim != 3:
        raise ScoreError(f"label_counts: labels must be [N, H, W], got {lab.shape}")
    n = len(Tissue)
    out = np.zeros((lab.shape[0], n), dtype=np.int64)
    for i, frame in enumerate(lab):
        c = np.bincount(frame.ravel().astype(np.intp, copy=False), minlength=n)
        if c.size > n or (frame.size and frame.min() < 0):
            raise ScoreError(f"label_counts: frame {i} has labels outside 0..{n - 1}")
        out[i] = c
    return out


def _kidney_pixels(counts: NDArray[np.int64]) -> NDArray[np.int64]:
    return counts[:, int(Tissue.KIDNEY_CAPSULE):int(Tissue.RENAL_SINUS) + 1].sum(axis=1)


def kidney_fraction_of(counts: NDArray[np.int64]) -> NDArray[np.float64]:
    """Kidney pixels / in-sector coupled (not ``NONE``) pixels per frame, from ``label_counts``
    (the definition of ``drake_us.ultrasound.kidney_fraction``)."""
    kid = _kidney_pixels(counts)
    valid = counts.sum(axis=1) - counts[:, int(Tissue.NONE)]
    return np.where(valid > 0, kid / np.maximum(valid, 1), 0.0).astype(np.float64)


def sinus_fraction(labels=None, counts: NDArray[np.int64] | None = None) -> NDArray[np.float64]:
    """Renal-sinus pixels / kidney pixels per frame ``[N]`` of labels ``[N, H, W]`` (or of their
    ``label_counts``); 0 where no kidney shows."""
    c = label_counts(labels) if counts is None else counts
    kid = _kidney_pixels(c)
    return np.where(kid > 0, c[:, int(Tissue.RENAL_SINUS)] / np.maximum(kid, 1), 0.0
                    ).astype(np.float64)


def kidney_long_axis_S(patient: Patient) -> NDArray[np.float64]:
    """Unit vector of the kidney's long axis in S (toward the upper pole)."""
    if patient.kidney is None:
        raise ScoreError("the patient model has no kidney")
    a = np.asarray(patient.kidney.outer.R_SE[:, 0], dtype=np.float64)
    return a / np.linalg.norm(a)


def plane_to_axis_angle_rad(q_SP, axis_S) -> NDArray[np.float64]:
    """Angle (rad) between the image plane's normal y_P and a line ``axis_S``, per frame [N]:
    0 when the plane is perpendicular to the line, 90° when the line lies in the plane."""
    y_P = quat_to_matrix(np.asarray(q_SP, dtype=np.float64).reshape(-1, 4))[:, :, 1]
    c = np.abs(y_P @ np.asarray(axis_S, dtype=np.float64))
    return np.arccos(np.clip(c, 0.0, 1.0))


class LongAxisReference:
    """The volunteer's long-axis reference view, rendered per force bin and cached.

    ``fraction(force_N)`` is the kidney fraction of the frame the ultrasound simulator renders at
    ``patient.kidney_long_axis_pose()`` with the force rounded to the nearest ``bin_N`` (clipped
    to ``[bin_N, max_force_N]``). ``renderer`` is ``drake_us.ultrasound.UltrasoundSimulator`` of
    the patient by default (anything with ``render_batch(q, p, f) -> (images, labels)``).
    """

    def __init__(self, patient: Patient, renderer=None, bin_N: float = 1.0,
                 max_force_N: float = 25.0) -> None:
        if renderer is None:

            renderer = UltrasoundSimulator(patient)
        if not (bin_N > 0 and max_force_N >= bin_N):
            raise ScoreError(f"LongAxisReference: need 0 < bin_N <= max_force_N, got {bin_N}, "
                             f"{max_force_N}")
        self.patient = patient
        self.renderer = renderer
        self.bin_N = float(bin_N)
        self.max_force_N = float(max_force_N)
        self.q_SP, self.p_SP = patient.kidney_long_axis_pose()
        self._fraction: dict[int, float] = {}
        self._sinus: dict[int, float] = {}

    def bins(self, force_N) -> NDArray[np.int64]:
        f = np.clip(np.asarray(force_N, dtype=np.float64), self.bin_N, self.max_force_N)
        return np.round(f / self.bin_N).astype(np.int64)

    def _fill(self, bins: NDArray[np.int64]) -> None:
        todo = sorted(set(int(b) for b in np.unique(bins)) - set(self._fraction))
        if not todo:
            return
        n = len(todo)
        f = np.array(todo, dtype=np.float64) * self.bin_N
        _, labels = self.renderer.render_batch(np.tile(self.q_SP, (n, 1)),
                                               np.tile(self.p_SP, (n, 1)), f)
        counts = label_counts(labels)
        for b, kf, sf in zip(todo, kidney_fraction_of(counts), sinus_fraction(counts=counts)):
            self._fraction[b] = float(kf)
            self._sinus[b] = float(sf)

    def fraction(self, force_N) -> NDArray[np.float64]:
        """Reference kidney fraction at each force (same shape as ``force_N``)."""
        b = self.bins(force_N)
        self._fill(b)
        return np.vectorize(self._fraction.__getitem__, otypes=[np.float64])(b)

    def sinus(self, force_N) -> NDArray[np.float64]:
        """The reference frame's renal-sinus fraction at each force."""
        b = self.bins(force_N)
        self._fill(b)
        return np.vectorize(self._sinus.__getitem__, otypes=[np.float64])(b)


_REFERENCES: dict[tuple[int, int, float], LongAxisReference] = {}


def long_axis_reference(volunteer_id: int, bin_N: float = 1.0) -> LongAxisReference:
    """The cached ``LongAxisReference`` of volunteer ``volunteer_id``'s default patient model
    (one per process, volunteer and bin width)."""

    key = (int(volunteer_id), default_seed(volunteer_id), float(bin_N))
    if key not in _REFERENCES:
        _REFERENCES[key] = LongAxisReference(make_patient(int(volunteer_id)), bin_N=bin_N)
    return _REFERENCES[key]


# ------------------------------------------------------------------------------- holds


@dataclass(frozen=True)
class ViewScore:
    """Whether a view was acquired (held), when (s from the scan start), and the longest run."""

    acquired: bool
    time_to_acquire_s: float
    longest_hold_s: float
    qualifying_frames: int

    def as_dict(self, prefix: str) -> dict:
        return {f"{prefix}_acquired": self.acquired,
                f"{prefix}_time_s": self.time_to_acquire_s,
                f"{prefix}_longest_hold_s": self.longest_hold_s,
                f"{prefix}_frames": self.qualifying_frames}


def frame_period_s(time_s) -> float:
    """The median spacing of frame times (s); NaN for fewer than two frames."""
    t = np.asarray(time_s, dtype=np.float64)
    return float(np.median(np.diff(t))) if t.size > 1 else float("nan")


def held_view(ok, time_s, hold_s: float, t0: float | None = None,
              period_s: float | None = None) -> ViewScore:
    """Score a per-frame boolean ``ok`` [N] over frame times ``time_s`` [N] (s).

    Runs of consecutive True frames last ``t_last − t_first + period_s`` (default: the median
    frame spacing); the view is acquired when one lasts ≥ ``hold_s`` (1e-9 s slack), at the
    first frame of the first such run minus ``t0`` (default: the first frame's time).
    """
    ok = np.asarray(ok, dtype=bool)
    t = np.asarray(time_s, dtype=np.float64)
    if ok.shape != t.shape or ok.ndim != 1:
        raise ScoreError(f"held_view: ok {ok.shape} and time_s {t.shape} must be equal [N]")
    if period_s is None:
        period_s = frame_period_s(t)
        if not math.isfinite(period_s):
            period_s = 0.0
    if t0 is None:
        t0 = float(t[0]) if t.size else 0.0
    if not ok.any():
        return ViewScore(False, float("nan"), 0.0, 0)
    edges = np.diff(np.concatenate([[0], ok.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
    durations = t[ends] - t[starts] + period_s
    held = np.flatnonzero(durations >= hold_s - 1e-9)
    when = float(t[starts[held[0]]] - t0) if held.size else float("nan")
    return ViewScore(bool(held.size), when, float(durations.max()), int(ok.sum()))


# ------------------------------------------------------------------------------- coverage


def kidney_voxels(patient: Patient, voxel_m: float = 0.001) -> NDArray[np.float64]:
    """Centres (m, in S) of the grid voxels inside the kidney's outer ellipsoid, ``[V, 3]``."""
    if patient.kidney is None:
        raise ScoreError("the patient model has no kidney")
    ell = patient.kidney.outer
    half = np.sqrt(np.sum((ell.R_SE * ell.semi_axes_m[None, :]) ** 2, axis=1))
    axes = [np.arange(c - h, c + h + voxel_m, voxel_m) for c, h in zip(ell.centre_S, half)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    return grid[ell.radius2(grid) <= 1.0]


def plane_coverage(voxels_S, pose_S, probe: ProbeSpec | None = None,
                   half_thickness_m: float = 0.002, chunk: int = 32) -> NDArray[np.bool_]:
    """Which voxels ``[V, 3]`` (S, m) lie within ``half_thickness_m`` of at least one of the
    image planes of the probe poses ``pose_S`` [N, 7], inside the imaged region: the sector
    (apex at ``(0, 0, -radius)`` in P, between the face arc and the imaging depth, within half the
    opening angle) and the displayed width. Returns a boolean [V]."""
    probe = probe or ProbeSpec()
    V64 = np.asarray(voxels_S, dtype=np.float64).reshape(-1, 3)
    poses = np.asarray(pose_S, dtype=np.float64).reshape(-1, 7)
    covered = np.zeros(V64.shape[0], dtype=bool)
    if poses.shape[0] == 0 or V64.shape[0] == 0:
        return covered
    # Work relative to the voxels' centroid in float32 (sub-micrometre rounding at these sizes).
    centre = V64.mean(axis=0)
    V = np.ascontiguousarray(V64 - centre, dtype=np.float32)
    reach = float(np.sqrt(np.max(np.sum((V64 - centre) ** 2, axis=1))))
    r = probe.radius_m
    half_angle = 0.5 * probe.sector_angle_rad
    half_width = 0.5 * probe.image_size * probe.pixel_size_m
    # A pose within DEDUPE_M (position) and DEDUPE_Q (quaternion entries) of an earlier one
    # adds (almost) nothing: a held probe is one plane.
    key = np.concatenate([np.round(poses[:, :4] / DEDUPE_Q), np.round(poses[:, 4:] / DEDUPE_M)],
                         axis=1)
    _, first = np.unique(key, axis=0, return_index=True)
    poses = poses[np.sort(first)]
    R_all = quat_to_matrix(poses[:, :4])                       # [N, 3, 3] R_SP
    off_all = np.einsum("nj,nji->ni", poses[:, 4:] - centre, R_all)  # face centre in P axes
    # Planes farther than the voxels' extent from their centroid cannot touch any voxel.
    keep = np.abs(off_all[:, 1]) <= reach + half_thickness_m
    R_all, off_all = R_all[keep].astype(np.float32), off_all[keep].astype(np.float32)
    for a in range(0, R_all.shape[0], chunk):
        R = R_all[a:a + chunk]
        off = off_all[a:a + chunk]
        todo = np.flatnonzero(~covered)                        # only voxels not yet covered
        if todo.size == 0:
            break
        Vt = V[todo]
        # y_P of every such voxel for every pose, [U, n]: (v − p) · y_P.
        y = Vt @ np.ascontiguousarray(R[:, :, 1].T)
        y -= off[:, 1]
        vi, ni = np.nonzero(np.abs(y) <= half_thickness_m)
        if vi.size == 0:
            continue
        Vi = Vt[vi]
        x = np.einsum("kj,kj->k", Vi, R[ni, :, 0]) - off[ni, 0]
        z = np.einsum("kj,kj->k", Vi, R[ni, :, 2]) - off[ni, 2] + np.float32(r)
        rho = np.hypot(x, z)
        inside = ((rho >= r) & (rho <= r + probe.depth_m)
                  & (np.abs(np.arctan2(x, z)) <= half_angle) & (np.abs(x) <= half_width))
        covered[todo[vi[inside]]] = True
    return covered


# ------------------------------------------------------------------------------- episode


@dataclass(frozen=True)
class EpisodeScores:
    """The ground-truth scores of one episode; ``extras`` holds the caller's other per-episode
    figures (force RMSE, max force, faults, w-distribution distance, ...), numbers only."""

    long_axis: ViewScore
    short_axis: ViewScore
    coverage: float
    n_frames: int
    n_scan_frames: int
    extras: dict[str, float] = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {**self.long_axis.as_dict("long_axis"), **self.short_axis.as_dict("short_axis"),
                "coverage": self.coverage, "n_frames": self.n_frames,
                "n_scan_frames": self.n_scan_frames, **self.extras}


class EpisodeScorer:
    """Scores episodes of one volunteer (patient model, long-axis reference, kidney voxels).

    Args:
      patient: the anatomy. reference: its ``LongAxisReference`` (made here by default).
      probe: the probe's geometry (``ProbeSpec()`` by default). config: ``ScoreConfig``.
    """

    def __init__(self, patient: Patient, reference: LongAxisReference | None = None,
                 probe: ProbeSpec | None = None, config: ScoreConfig | None = None) -> None:
        self.config = c = config or ScoreConfig()
        self.patient = patient
        self.reference = reference or LongAxisReference(patient, bin_N=c.force_bin_N)
        self.probe = probe or ProbeSpec()
        self.long_axis_S = kidney_long_axis_S(patient)
        self.voxels_S = kidney_voxels(patient, c.voxel_m)

    def frame_features(self, run: EpisodeRun) -> dict[str, NDArray]:
        """Per-frame quantities behind the scores (all [N])."""
        counts = label_counts(run.labels)
        return {
            "kidney_fraction": kidney_fraction_of(counts),
            "sinus_fraction": sinus_fraction(counts=counts),
            "reference_fraction": self.reference.fraction(run.normal_force_N),
            "plane_to_long_axis_rad": plane_to_axis_angle_rad(run.pose_S[:, :4],
                                                              self.long_axis_S),
        }

    def score(self, run: EpisodeRun, extras: Mapping[str, float] | None = None
              ) -> EpisodeScores:
        c = self.config
        scan = run.phase == c.scan_phase
        if not scan.any():
            none = ViewScore(False, float("nan"), 0.0, 0)
            return EpisodeScores(none, none, 0.0, len(run), 0, dict(extras or {}))
        feat = self.frame_features(run)
        t0 = float(run.time_s[scan][0])
        period = frame_period_s(run.time_s)
        kf = feat["kidney_fraction"]
        long_ok = scan & (kf >= c.long_axis_ratio * feat["reference_fraction"]) & (kf > 0) \
            & (feat["sinus_fraction"] >= c.min_sinus_fraction)
        short_ok = scan & (feat["plane_to_long_axis_rad"] <= c.short_axis_max_rad) \
            & (kf >= c.visible_fraction)
        cov_frames = scan & (run.normal_force_N >= c.coverage_min_force_N)
        covered = plane_coverage(self.voxels_S, run.pose_S[cov_frames], self.probe,
                                 c.slice_half_thickness_m)
        return EpisodeScores(
            long_axis=held_view(long_ok, run.time_s, c.hold_s, t0, period),
            short_axis=held_view(short_ok, run.time_s, c.hold_s, t0, period),
            coverage=float(covered.mean()) if covered.size else 0.0,
            n_frames=len(run), n_scan_frames=int(scan.sum()),
            extras={k: float(v) for k, v in (extras or {}).items()},
        )


# ------------------------------------------------------------------------------- intervals


def wilson_interval(successes: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson score interval of a binomial rate (95 % for the default z); (nan, nan) for n=0."""
    if n < 0 or not 0 <= successes <= n:
        raise ScoreError(f"wilson_interval: need 0 <= successes <= n, got {successes}, {n}")
    if n == 0:
        return float("nan"), float("nan")
    p = successes / n
    d = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / d
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    lo = 0.0 if successes == 0 else max(0.0, centre - half)
    hi = 1.0 if successes == n else min(1.0, centre + half)
    return lo, hi


def t_interval(values, confidence: float = 0.95) -> tuple[float, float, float]:
    """(mean, low, high): Student-t interval of the mean of the finite ``values`` (NaN bounds
    with fewer than two; all NaN with none)."""
    x = np.asarray(values, dtype=np.float64)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return float("nan"), float("nan"), float("nan")
    m = float(x.mean())
    if x.size < 2:
        return m, float("nan"), float("nan")
    from scipy.special import stdtrit  # here, not at import: scipy costs ~1 s of scan start-up

    h = float(stdtrit(x.size - 1, 0.5 + confidence / 2) * x.std(ddof=1) / math.sqrt(x.size))
    return m, m - h, m + h


def bootstrap_interval(values, confidence: float = 0.95, n_boot: int = 2000, seed: int = 0,
                       statistic=np.mean) -> tuple[float, float, float]:
    """(statistic, low, high): percentile bootstrap interval over the finite ``values``."""
    x = np.asarray(values, dtype=np.float64)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return float("nan"), float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    stats = statistic(x[rng.integers(0, x.size, (n_boot, x.size))], axis=1)
    a = (1 - confidence) / 2
    return float(statistic(x)), float(np.quantile(stats, a)), float(np.quantile(stats, 1 - a))


# ------------------------------------------------------------------------------- aggregate


def aggregate(policy: str, episodes: Sequence[EpisodeScores]) -> dict:
    """One table row for ``policy``: rates with Wilson 95 % intervals (``*_rate``, ``*_ci``),
    means with t intervals (``*_mean``, ``*_ci``; the time to acquire over the episodes that
    acquired), and for each extra its mean, interval and maximum over the episodes."""
    n = len(episodes)
    row: dict = {"policy": policy, "episodes": n}
    for view in ("long_axis", "short_axis"):
        scores = [getattr(e, view) for e in episodes]
        k = sum(s.acquired for s in scores)
        row[f"{view}_successes"] = k
        row[f"{view}_rate"] = k / n if n else float("nan")
        row[f"{view}_ci"] = wilson_interval(k, n)
        m, lo, hi = t_interval([s.time_to_acquire_s for s in scores if s.acquired])
        row[f"{view}_time_s_mean"], row[f"{view}_time_s_ci"] = m, (lo, hi)
    m, lo, hi = t_interval([e.coverage for e in episodes])
    row["coverage_mean"], row["coverage_ci"] = m, (lo, hi)
    keys = sorted({k for e in episodes for k in e.extras})
    for k in keys:
        vals = np.array([e.extras.get(k, np.nan) for e in episodes], dtype=np.float64)
        m, lo, hi = t_interval(vals)
        row[f"{k}_mean"], row[f"{k}_ci"] = m, (lo, hi)
        row[f"{k}_max"] = float(np.nanmax(vals)) if np.isfinite(vals).any() else float("nan")
    return row


def format_table(rows: Sequence[dict], extras: Sequence[str] = ()) -> str:
    """A Markdown table of ``aggregate`` rows: rates and coverage in %, with their intervals."""
    def pct(v, ci):
        if not math.isfinite(v):
            return "–"
        # a fraction's interval is shown within [0, 100] % (t intervals of few episodes
        # reach past the ends)
        lo, hi = max(0.0, ci[0]), min(1.0, ci[1])
        return f"{100 * v:.0f} %" + (f" [{100 * lo:.0f}, {100 * hi:.0f}]"
                                     if math.isfinite(ci[0]) else "")

    def num(v, ci, fmt="{:.2f}"):
        if not math.isfinite(v):
            return "–"
        s = fmt.format(v)
        return s + (f" [{fmt.format(ci[0])}, {fmt.format(ci[1])}]" if math.isfinite(ci[0])
                    else "")

    head = ["policy", "n", "long-axis", "time (s)", "short-axis", "coverage", *extras]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [r["policy"], str(r["episodes"]), pct(r["long_axis_rate"], r["long_axis_ci"]),
                 num(r["long_axis_time_s_mean"], r["long_axis_time_s_ci"], "{:.1f}"),
                 pct(r["short_axis_rate"], r["short_axis_ci"]),
                 pct(r["coverage_mean"], r["coverage_ci"])]
        cells += [num(r.get(f"{k}_mean", float("nan")), r.get(f"{k}_ci", (np.nan, np.nan)))
                  for k in extras]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)
