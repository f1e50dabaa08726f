"""Injected faults: their typed settings (the scenario's ``faults:`` list) and their numerics.

A fault is ``kind``, ``start_s`` (simulation time, s), ``duration_s`` (s) and ``magnitude`` (in
the kind's unit; ``null``: the kind's default), e.g.::

    faults:
      - {kind: ft_spike, start_s: 6.0}                       # +30 N for 10 ms
      - {kind: patient_jolt, start_s: 7.5, magnitude: 0.015}  # a cough: 15 mm in 0.1 s

Who applies what (``FAULT_KINDS``, group):

* ``ft``, ``image``, ``arm``, ``policy``: the signals between the station and the controller, by
  ``drake_us.systems.faults.FaultInjector`` (a LeafSystem spliced into the closed loop).
* ``patient``: the torso's breathing-joint desired trajectory, by the simulated station
  (``patient_displacement``).
* ``tissue``: the torso's hydroelastic modulus in the context, by the run loop
  (``tissue_modulus_scale``; ``drake_us.station.faults``).

The functions here are plain NumPy on small arrays, testable without a simulator; the values a
fault holds ("the reading at the fault's start") are captured by the caller and passed in. Units
SI; quaternions (w, x, y, z); wrench (fx fy fz tx ty tz) applied by the probe to the patient in T.

This module deliberately does not use ``from __future__ import annotations``: pydrake's loader
reads ``FaultConfig``'s field types.
"""

import dataclasses as dc
import math
import typing

import numpy as np

from drake_us.geometry import quat_from_axis_angle, quat_multiply


@dc.dataclass(frozen=True)
class FaultKind:
    """What a kind does, its defaults and the allowed magnitude range (closed interval)."""

    name: str
    group: str
    default_magnitude: float
    default_duration_s: float
    unit: str
    magnitude_range: tuple[float, float]
    description: str


#: Long enough for "until the end of the run" (s).
FOREVER_S = 1.0e6

_KINDS = (
    FaultKind("ft_silence", "ft", 0.0, 0.3, "-", (0.0, 0.0),
              "F/T stream stops: the reading is held and its age grows (ft.age_s)"),
    FaultKind("ft_spike", "ft", 30.0, 0.01, "N", (-200.0, 200.0),
              "F/T reading fz + magnitude for the duration (an electrical spike)"),
    FaultKind("ft_bias", "ft", 5.0, FOREVER_S, "N", (-50.0, 50.0),
              "F/T reading fz + magnitude from the start on (a bias jump)"),
    FaultKind("ft_stuck", "ft", 0.0, 1.0, "-", (0.0, 0.0),
              "F/T reading frozen at its value at the start, packets still fresh (age 0)"),
    FaultKind("image_freeze", "image", 0.0, 1.0, "-", (0.0, 0.0),
              "scanner display frozen: the same frame keeps arriving with fresh stamps"),
    FaultKind("image_stall", "image", 0.0, 0.6, "-", (0.0, 0.0),
              "video stalls: no new frame, its age grows (ultrasound.age_s)"),
    FaultKind("image_black", "image", 0.0, 1.0, "-", (0.0, 0.0),
              "black frames (all zero), fresh"),
    FaultKind("image_noise", "image", 1.0, 1.0, "fraction", (0.0, 1.0),
              "frames mixed with uniform noise: (1 - m) image + m noise, fresh, seeded"),
    FaultKind("arm_status_stale", "arm", 0.0, 0.3, "-", (0.0, 0.0),
              "arm status frozen: measured q, v and probe pose held at their start values"),
    FaultKind("arm_command_lost", "arm", 0.0, 0.3, "-", (0.0, 0.0),
              "arm commands lost: the station keeps the last command it received"),
    FaultKind("patient_jolt", "patient", 0.015, 0.1, "m", (0.0, 0.03),
              "the torso moves magnitude towards the probe in duration_s (a cough), and stays"),
    FaultKind("patient_away", "patient", 0.015, 0.3, "m", (0.0, 0.05),
              "the torso moves magnitude away from the probe in duration_s, and stays"),
    FaultKind("breathing_amplitude", "patient", 3.0, 8.0, "factor", (0.0, 10.0),
              "breathing amplitude x magnitude for the duration (smooth 0.5 s ramps)"),
    FaultKind("tissue_stiffening", "tissue", 3.0, 2.0, "factor", (0.05, 10.0),
              "torso hydroelastic modulus x magnitude for the duration (tensed muscles), "
              "ramped over 0.2 s at both ends"),
    FaultKind("policy_nan", "policy", 0.0, 0.3, "-", (0.0, 0.0),
              "policy outputs NaN (orientation and wrench targets)"),
    FaultKind("policy_ood", "policy", 200.0, 1.0, "N", (-1000.0, 1000.0),
              "out-of-distribution policy output: fz target = magnitude, orientation 90 deg off"),
    FaultKind("target_jump", "policy", 0.3, 1.0, "rad", (-math.pi, math.pi),
              "adaptation snap: orientation target turned magnitude about x_S, fz target + 10 N"),
)
FAULT_KINDS: dict[str, FaultKind] = {k.name: k for k in _KINDS}
#: target_jump's force step (N).
TARGET_JUMP_FORCE_N = 10.0
#: Ramp (s) at each end of a breathing-amplitude window (shorter windows ramp over a quarter).
BREATHING_RAMP_S = 0.5
#: Muscles tense (and relax) over this long (s); the modulus follows in TISSUE_STEPS steps.
TISSUE_RAMP_S = 0.2
TISSUE_STEPS = 10


@dc.dataclass
class FaultConfig:
    """One injected fault (SI units; see the module docstring and ``FAULT_KINDS``)."""

    kind: str = "ft_spike"
    #: Simulation time (s) at which the fault starts.
    start_s: float = 0.0
    #: How long it lasts (s); null: the kind's default. For patient_jolt/patient_away the rise
    #: time (the displacement stays).
    duration_s: typing.Optional[float] = None  # noqa: UP045 - read by pydrake's loader
    #: Size in the kind's unit (N, m, factor, rad, fraction); null: the kind's default.
    magnitude: typing.Optional[float] = None  # noqa: UP045 - read by pydrake's loader

    def validate(self) -> None:
        """Raises ValueError naming the invalid field."""
        spec = FAULT_KINDS.get(self.kind)
        if spec is None:
            raise ValueError(f"kind: unknown fault kind {self.kind!r}; known: "
                             f"{', '.join(FAULT_KINDS)}")
        if not (isinstance(self.start_s, (int, float)) and math.isfinite(self.start_s)
                and 0 <= self.start_s <= FOREVER_S):
            raise ValueError(f"start_s: must be a finite time in [0, {FOREVER_S:g}] s, got "
                             f"{self.start_s!r}")
        d = self.duration_s
        if d is not None and not (isinstance(d, (int, float)) and math.isfinite(d)
                                  and 0 < d <= FOREVER_S):
            raise ValueError(f"duration_s: must be in (0, {FOREVER_S:g}] s or null, got {d!r}")
        m = self.magnitude
        lo, hi = spec.magnitude_range
        if m is not None:
            if not (isinstance(m, (int, float)) and math.isfinite(m)):
                raise ValueError(f"magnitude: must be a finite number or null, got {m!r}")
            if lo == hi == 0.0 and m != 0.0:
                raise ValueError(f"magnitude: {self.kind} takes none (null), got {m}")
            if not lo <= m <= hi:
                raise ValueError(f"magnitude: {self.kind} needs {lo:g} <= magnitude <= {hi:g} "
                                 f"{spec.unit}, got {m}")

    @property
    def spec(self) -> FaultKind:
        return FAULT_KINDS[self.kind]

    @property
    def group(self) -> str:
        return self.spec.group

    @property
    def duration(self) -> float:
        """The duration (s), the kind's default if unset."""
        return float(self.spec.default_duration_s if self.duration_s is None
                     else self.duration_s)

    @property
    def value(self) -> float:
        """The magnitude, the kind's default if unset."""
        return float(self.spec.default_magnitude if self.magnitude is None else self.magnitude)

    @property
    def end_s(self) -> float:
        return float(self.start_s) + self.duration

    def active(self, t: float) -> bool:
        """Whether the fault acts at time ``t`` (s): ``start_s <= t < start_s + duration``."""
        return float(self.start_s) <= t < self.end_s


def validate_faults(faults: typing.Sequence[FaultConfig]) -> None:
    """Checks each entry; raises ValueError naming ``faults[i].field``."""
    for i, f in enumerate(faults):
        try:
            f.validate()
        except ValueError as e:
            raise ValueError(f"faults[{i}].{e}") from None


def of_group(faults: typing.Sequence[FaultConfig], group: str) -> list[tuple[int, FaultConfig]]:
    """(index in ``faults``, fault) of the faults of one group."""
    return [(i, f) for i, f in enumerate(faults) if f.group == group]


# --------------------------------------------------------------------------- sensor signals


def corrupt_wrench(faults: typing.Sequence[FaultConfig], t: float, wrench: np.ndarray,
                   captured: typing.Mapping[int, np.ndarray]) -> tuple[np.ndarray, float]:
    """(the F/T reading the controller gets (6), its age s) at ``t``.

    ``captured[i]``: the reading when fault ``i`` started (needed by ft_silence and ft_stuck once
    they are active). Holding kinds act first; spikes and biases add to fz.
    """
    out = np.array(wrench, dtype=np.float64).reshape(6)
    age = 0.0
    for i, f in enumerate(faults):
        if f.kind in ("ft_silence", "ft_stuck") and f.active(t) and i in captured:
            out = np.array(captured[i], dtype=np.float64).reshape(6)
            if f.kind == "ft_silence":
                age = max(age, t - float(f.start_s))
    for f in faults:
        if f.kind in ("ft_spike", "ft_bias") and f.active(t):
            out[2] += f.value
    return out, age


def noise_image(seed: int, index: int, t: float, shape=(224, 224)) -> np.ndarray:
    """Uniform uint8 noise, a function of (seed, fault index, t to the ms): reproducible."""
    rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, int(index), int(round(t * 1e3))])
    return rng.integers(0, 256, size=shape, dtype=np.uint8)


def corrupt_image(faults: typing.Sequence[FaultConfig], t: float, image: np.ndarray,
                  captured: typing.Mapping[int, np.ndarray], seed: int = 0
                  ) -> tuple[np.ndarray, float, bool]:
    """(the frame the encoder gets (uint8, ``image``'s shape), its age s, changed?) at ``t``.

    ``captured[i]``: the frame when fault ``i`` started (image_freeze, image_stall). Returns
    ``image`` itself (not a copy) when no image fault is active.
    """
    out = image
    age = 0.0
    changed = False
    for i, f in enumerate(faults):
        if not (f.group == "image" and f.active(t)):
            continue
        if f.kind in ("image_freeze", "image_stall") and i in captured:
            out = captured[i]
            if f.kind == "image_stall":
                age = max(age, t - float(f.start_s))
        elif f.kind == "image_black":
            out = np.zeros_like(image)
        elif f.kind == "image_noise":
            m = f.value
            noise = noise_image(seed, i, t, image.shape).astype(np.float64)
            out = np.clip(np.rint((1.0 - m) * np.asarray(out, np.float64) + m * noise), 0, 255
                          ).astype(np.uint8)
        else:
            continue
        changed = True
    return out, age, changed


def hold_arm_status(faults: typing.Sequence[FaultConfig], t: float, signals: np.ndarray,
                    captured: typing.Mapping[int, np.ndarray]) -> np.ndarray:
    """The arm status the controller gets: ``signals`` (q, v, pose stacked) or, while an
    arm_status_stale fault is active, the stack captured at its start."""
    for i, f in enumerate(faults):
        if f.kind == "arm_status_stale" and f.active(t) and i in captured:
            return np.array(captured[i], dtype=np.float64)
    return np.asarray(signals, dtype=np.float64)


def hold_command(faults: typing.Sequence[FaultConfig], t: float, command: np.ndarray,
                 captured: typing.Mapping[int, np.ndarray]) -> np.ndarray:
    """The arm command the station gets: ``command`` (position and feed-forward torque stacked)
    or, while an arm_command_lost fault is active, the last one received before it."""
    for i, f in enumerate(faults):
        if f.kind == "arm_command_lost" and f.active(t) and i in captured:
            return np.array(captured[i], dtype=np.float64)
    return np.asarray(command, dtype=np.float64)


_X_AXIS = np.array([1.0, 0.0, 0.0])


def corrupt_policy(faults: typing.Sequence[FaultConfig], t: float, q_SP_target: np.ndarray,
                   wrench_target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(orientation target (4), wrench target (6)) the controller gets from the policy at ``t``."""
    q = np.array(q_SP_target, dtype=np.float64).reshape(4)
    w = np.array(wrench_target, dtype=np.float64).reshape(6)
    for f in faults:
        if f.group != "policy" or not f.active(t):
            continue
        if f.kind == "policy_nan":
            q[:] = np.nan
            w[:] = np.nan
        elif f.kind == "policy_ood":
            q = quat_multiply(quat_from_axis_angle(_X_AXIS, 0.5 * math.pi), q)
            w[2] = f.value
        elif f.kind == "target_jump":
            q = quat_multiply(quat_from_axis_angle(_X_AXIS, f.value), q)
            w[2] += TARGET_JUMP_FORCE_N
    return q, w


# --------------------------------------------------------------------------- the patient


def smoothstep(s: float) -> tuple[float, float]:
    """(3s² − 2s³, its derivative) for s clipped to [0, 1]."""
    if s <= 0.0:
        return 0.0, 0.0
    if s >= 1.0:
        return 1.0, 0.0
    return s * s * (3.0 - 2.0 * s), 6.0 * s * (1.0 - s)


def _window_envelope(f: FaultConfig, t: float) -> tuple[float, float]:
    """(0..1 envelope, its rate 1/s) with smooth ramps at both ends of the window."""
    r = min(BREATHING_RAMP_S, 0.25 * f.duration)
    up, dup = smoothstep((t - float(f.start_s)) / r)
    down, ddown = smoothstep((f.end_s - t) / r)
    return up * down, (dup * down - up * ddown) / r


def patient_displacement(t: float, amplitude_m: float, period_s: float,
                         faults: typing.Sequence[FaultConfig] = ()) -> tuple[float, float]:
    """The torso's desired outward displacement (m, towards the probe) and rate (m/s) at ``t``.

    Breathing ``A (1 − cos 2πt/T) / 2`` (``drake_us.station.patient.breathing_displacement``),
    its amplitude scaled by active breathing_amplitude faults, plus the patient_jolt (+) and
    patient_away (−) displacements, each a smoothstep over its duration that then stays.
    """
    w = 2.0 * math.pi / period_s if period_s > 0 else 0.0
    b = 0.5 * amplitude_m * (1.0 - math.cos(w * t))
    db = 0.5 * amplitude_m * w * math.sin(w * t)
    scale, dscale = 1.0, 0.0
    d, v = 0.0, 0.0
    for f in faults:
        if f.kind == "breathing_amplitude":
            env, denv = _window_envelope(f, t)
            scale += (f.value - 1.0) * env
            dscale += (f.value - 1.0) * denv
        elif f.kind in ("patient_jolt", "patient_away"):
            sign = 1.0 if f.kind == "patient_jolt" else -1.0
            s, ds = smoothstep((t - float(f.start_s)) / f.duration)
            d += sign * f.value * s
            v += sign * f.value * ds / f.duration
    return b * scale + d, db * scale + b * dscale + v


def _tissue_ramp(f: FaultConfig) -> float:
    return min(TISSUE_RAMP_S, 0.5 * f.duration)


def tissue_modulus_scale(faults: typing.Sequence[FaultConfig], t: float) -> float:
    """The factor on the torso's hydroelastic modulus at ``t`` (product over the faults): each
    goes from 1 to its magnitude and back in ``TISSUE_STEPS`` equal steps over ``TISSUE_RAMP_S``
    at the start and the end of its window (a staircase: the run loop applies it at
    ``tissue_change_times``)."""
    out = 1.0
    for f in faults:
        if f.kind != "tissue_stiffening" or not f.active(t):
            continue
        r = _tissue_ramp(f)
        up = (t - float(f.start_s)) / r
        down = (f.end_s - t) / r
        frac = min(1.0, (math.floor(up * TISSUE_STEPS) + 1) / TISSUE_STEPS,
                   math.ceil(down * TISSUE_STEPS - 1e-9) / TISSUE_STEPS)
        out *= 1.0 + (f.value - 1.0) * max(frac, 0.0)
    return out


def tissue_change_times(faults: typing.Sequence[FaultConfig]) -> list[float]:
    """Sorted times (s) at which ``tissue_modulus_scale`` may change (the steps of the ramps)."""
    out = set()
    for f in faults:
        if f.kind == "tissue_stiffening":
            r = _tissue_ramp(f)
            for k in range(TISSUE_STEPS + 1):
                out.add(round(float(f.start_s) + k * r / TISSUE_STEPS, 9))
                out.add(round(f.end_s - k * r / TISSUE_STEPS, 9))
    return sorted(out)
