"""The synthetic sonographer's decision logic: one step of its examination strategy.

One pure step function, ``strategy_step``, is shared by the data-set generator
(``drake_us.demos.sonographer.SyntheticSonographer``, which adds the hand: force lag, tremor,
slide) and the expert that drives the Drake station in closed loop
(``drake_us.systems.expert.ExpertSonographerSystem``, where the controller is the hand).

Per frame (the image rate, 10 Hz in the data set) the strategy reads what the previous frame
showed (``view_stats`` of the label map: kidney fraction, centroid column and row) and updates
its commanded orientation ``orientation(yaw, fan, rock)`` (q_SP, rad) and normal force (N):

- ALIGN: vertical, light contact, until the caller says the alignment is done;
- SEARCH: fan (tilt about the array axis x_P) with a growing amplitude until the kidney shows;
- LONG_AXIS: rotate about the beam axis z_P one way and back, remembering the yaw at which the
  kidney looked largest (the long-axis cut is the largest), then settle there;
- CENTRE: rock (tilt about the elevation axis y_P) to bring the kidney to the image centre, and
  press until it sits at the habit's depth (harder on high-BMI volunteers, capped);
- SWEEP: fan back and forth through the organ while keeping it centred and the force steady;
  optionally one SHORT_AXIS excursion (a quarter turn about the beam, the fan going on);
- a kidney lost for more than 15 frames sends it back to SEARCH around the current angles.

The per-demonstration habits (``Habits``) are drawn by ``sample_habits`` in the order the data
set has always drawn them, so the generated data do not depend on this module's existence.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from enum import IntEnum

import numpy as np

from drake_us.geometry import quat_from_axis_angle, quat_multiply, quat_to_matrix


class Phase(IntEnum):
    """The sonographer's phase (recorded per frame as ``truth["phase"]``)."""

    ALIGN = 0
    SEARCH = 1
    LONG_AXIS = 2
    CENTRE = 3
    SWEEP = 4
    SHORT_AXIS = 5


#: The kidney counts as visible when it covers this fraction of the image (``view_stats``);
#: ``SonographerConfig.kidney_visible_fraction`` sets a demonstration's ``Habits``.
KIDNEY_VISIBLE_FRACTION = 0.02
#: Frames without the kidney after which CENTRE/SWEEP/SHORT_AXIS go back to SEARCH.
LOST_FRAMES = 15


def view_stats(labels: np.ndarray, kidney_labels: np.ndarray) -> tuple[float, float, float]:
    """(kidney fraction of the image, kidney centroid column in [0, 1], centroid row in [0, 1]).

    The fraction is of all pixels of the label map (the screen), unlike
    ``drake_us.ultrasound.kidney_fraction`` (of the coupled sector only).
    """
    mask = np.isin(labels, kidney_labels)
    n = int(mask.sum())
    if n == 0:
        return 0.0, 0.5, 0.5
    rows, cols = np.nonzero(mask)
    h, w = labels.shape
    return n / labels.size, float(cols.mean()) / (w - 1), float(rows.mean()) / (h - 1)


def orientation(yaw: float, fan: float, rock: float) -> np.ndarray:
    """q_SP: rotate about z_S (yaw), then about the new x (fan), then the new y (rock); rad."""
    qz = quat_from_axis_angle([0.0, 0.0, 1.0], yaw)
    qx = quat_from_axis_angle([1.0, 0.0, 0.0], fan)
    qy = quat_from_axis_angle([0.0, 1.0, 0.0], rock)
    return quat_multiply(quat_multiply(qz, qx), qy)


def orientation_angles(q_SP: np.ndarray) -> tuple[float, float, float]:
    """(yaw, fan, rock) in rad with ``orientation(yaw, fan, rock) == q_SP`` (z-x-y Euler angles).

    ``R = Rz(yaw) Rx(fan) Ry(rock)``; unique for |fan| < 90°, which the strategy never leaves.
    """
    R = quat_to_matrix(np.asarray(q_SP, dtype=np.float64).reshape(4))
    fan = float(np.arcsin(np.clip(R[2, 1], -1.0, 1.0)))
    yaw = float(np.arctan2(-R[0, 1], R[1, 1]))
    rock = float(np.arctan2(-R[2, 0], R[2, 2]))
    return yaw, fan, rock


@dataclass(frozen=True)
class Habits:
    """One demonstration's habits (sampled per demonstration by ``sample_habits``).

    Forces in N, angles in rad, rates in rad/s, durations in frames (``*_T``) or s.
    """

    align_T: int             # frames of vertical alignment (data set; the expert: controller's)
    f_align: float           # N while aligning
    f_max: float             # N, the most this hand presses
    f_base: float            # N, search force (grows with BMI)
    depth_goal: float        # image row fraction where the kidney should sit
    tremor: float            # rad, orientation tremor of the hand (hand only)
    f_tremor: float          # N, force tremor of the hand (hand only)
    sweep_amp: float         # rad, fan amplitude of the sweep
    sweep_period: float      # s
    yaw_span: float          # rad, how far the long-axis search turns
    yaw_rate: float          # rad/s, how fast the hand turns
    yaw_dir: float           # +1 / -1, which way it turns first
    rock_gain: float         # centring gain
    search_rate: float       # rad/s, growth of the search fan amplitude
    long_axis_T: int         # frames of the long-axis search
    centre_T: int            # frames of centring
    short_axis: bool         # whether this demonstration makes a short-axis excursion
    short_T: int             # frames of the short-axis excursion
    total_T: int             # frames of the whole demonstration (times the short-axis turn)
    visible_fraction: float = KIDNEY_VISIBLE_FRACTION  # kidney "visible" from this area on
    fan_centre_T: int = 0    # frames of the fan-centring scan that opens CENTRE (0: none)
    fan_centre_span: float = float(np.radians(12.0))  # rad, how far that scan fans each way


def sample_habits(cfg, rng: np.random.Generator, bmi: float, duration_s: float) -> Habits:
    """Draws one demonstration's habits from ``cfg`` (a ``SonographerConfig``) and ``rng``.

    The draws are in the data set's historical order; ``duration_s`` (s) sets ``total_T`` and caps
    the alignment at half of it.
    """
    u = lambda r: rng.uniform(*r)  # noqa: E731
    T = int(round(duration_s * cfg.rate_hz))
    align_T = int(round(min(u(cfg.align_s), 0.5 * duration_s) * cfg.rate_hz))
    f_align = u(cfg.align_force_n)
    f_max = min(u(cfg.max_force_n), cfg.force_limit_n)
    f_base = float(np.clip(3.0 + 0.8 * (bmi - 16.0) + rng.normal(0, 1.0), 2.5, f_max))
    depth_goal = rng.uniform(0.42, 0.58)
    tremor = np.radians(u(cfg.tremor_deg))
    f_tremor = u(cfg.force_tremor_n)
    sweep_amp = np.radians(u(cfg.sweep_amplitude_deg))
    sweep_period = u(cfg.sweep_period_s)
    yaw_span = np.radians(rng.uniform(25.0, 40.0))
    yaw_rate = np.radians(rng.uniform(25.0, 40.0))
    yaw_dir = 1.0 if rng.random() < 0.5 else -1.0
    rock_gain = rng.uniform(0.15, 0.35)
    search_rate = np.radians(rng.uniform(2.0, 4.0))
    long_axis_T = int(rng.uniform(6, 9) * cfg.rate_hz)
    centre_T = int(rng.uniform(3, 5) * cfg.rate_hz)
    short_axis = rng.random() < cfg.short_axis_probability
    short_T = int(rng.uniform(8, 14) * cfg.rate_hz)
    fan_centre_T = int(round(cfg.fan_centre_s * cfg.rate_hz))
    return Habits(align_T=align_T, f_align=f_align, f_max=f_max, f_base=f_base,
                  depth_goal=depth_goal, tremor=tremor, f_tremor=f_tremor, sweep_amp=sweep_amp,
                  sweep_period=sweep_period, yaw_span=yaw_span, yaw_rate=yaw_rate,
                  yaw_dir=yaw_dir, rock_gain=rock_gain, search_rate=search_rate,
                  long_axis_T=long_axis_T, centre_T=centre_T, short_axis=bool(short_axis),
                  short_T=short_T, total_T=T, visible_fraction=cfg.kidney_visible_fraction,
                  fan_centre_T=fan_centre_T)


@dataclass(frozen=True)
class StrategyState:
    """What the strategy carries from frame to frame (angles rad, force N, times s or frames).

    ``yaw, fan, rock`` and ``f_cmd`` are the command (``orientation(yaw, fan, rock)``, N).
    Converts to and from a flat float vector for a Drake context (``to_vector``/``from_vector``).
    """

    phase: Phase = Phase.ALIGN
    t_phase: int = 0           # frames in the current phase
    yaw: float = 0.0
    fan: float = 0.0
    rock: float = 0.0
    f_cmd: float = 0.0
    search_t: float = 0.0      # s searching
    search_dir: float = 1.0
    yaw_start: float = 0.0
    best_yaw: float = 0.0
    best_area: float = 0.0
    fan_centre: float = 0.0
    sweep_t: float = 0.0       # s sweeping
    lost: int = 0              # frames without the kidney
    yaw_base: float = 0.0      # the long-axis yaw the sweep returns to
    short_done: bool = False
    fan_start: float = 0.0     # fan where the fan-centring scan began
    best_fan: float = 0.0      # fan of the largest kidney view of that scan

    def to_vector(self) -> np.ndarray:
        return np.array([float(getattr(self, f.name)) for f in fields(self)])

    @classmethod
    def from_vector(cls, x) -> StrategyState:
        a = np.asarray(x, dtype=np.float64).reshape(-1)
        names = [f.name for f in fields(cls)]
        if a.shape != (len(names),):
            raise ValueError(f"StrategyState.from_vector: expected {len(names)} values, got "
                             f"{a.shape}")
        kw = {n: float(v) for n, v in zip(names, a)}
        kw["phase"] = Phase(int(round(kw["phase"])))
        kw["t_phase"] = int(round(kw["t_phase"]))
        kw["lost"] = int(round(kw["lost"]))
        kw["short_done"] = kw["short_done"] > 0.5
        return cls(**kw)

    @property
    def q_SP(self) -> np.ndarray:
        """The commanded orientation (w, x, y, z) in S."""
        return orientation(self.yaw, self.fan, self.rock)


STATE_SIZE = len(fields(StrategyState))


def initial_state(habits: Habits, yaw: float = 0.0, search_dir: float = 1.0,
                  fan: float = 0.0, rock: float = 0.0) -> StrategyState:
    """The state before the first frame: ALIGN at ``(yaw, fan, rock)`` with the habit's light
    alignment force; ``search_dir`` (+1/-1) is which way the search fans first."""
    return StrategyState(yaw=float(yaw), fan=float(fan), rock=float(rock),
                         f_cmd=float(habits.f_align), search_dir=float(search_dir))


def strategy_step(s: StrategyState, view: tuple[float, float, float], t: int,
                  align_done: bool, h: Habits, dt: float,
                  rng: np.random.Generator, rendered_yaw: float | None = None,
                  rendered_fan: float | None = None) -> StrategyState:
    """One frame of the strategy: the state after acting on ``view`` (of the previous frame).

    Args:
      s: the state after the previous frame.
      view: ``view_stats`` of the previous frame's label map (area, centroid col, row).
      t: this frame's index from the start of the examination (times the short-axis turn
        against ``h.total_T``).
      align_done: whether the vertical alignment is over (ALIGN then goes to SEARCH).
      h: the habits; dt: the frame period (s).
      rng: draws the search's small yaw jitter (SEARCH only).
      rendered_yaw: the yaw (rad) of the frame ``view`` was taken from, which the long-axis
        search remembers with the largest view; None: the commanded ``s.yaw`` (the data set's
        hand executes its command at once; a robot behind a rate-limited controller lags it,
        and the closed-loop expert passes the measured yaw).
      rendered_fan: likewise the fan (rad) of that frame, which the fan-centring scan remembers.

    Pure apart from the draws from ``rng``; ``t_phase`` counts this frame.
    """
    area, cx, cy = view
    phase, t_phase = s.phase, s.t_phase
    yaw, fan, rock, f_cmd = s.yaw, s.fan, s.rock, s.f_cmd
    search_t, search_dir = s.search_t, s.search_dir
    yaw_start, best_yaw, best_area = s.yaw_start, s.best_yaw, s.best_area
    fan_centre, sweep_t, lost = s.fan_centre, s.sweep_t, s.lost
    yaw_base, short_done = s.yaw_base, s.short_done
    fan_start, best_fan = s.fan_start, s.best_fan
    T = h.total_T
    fan_scan = phase == Phase.CENTRE and t_phase < h.fan_centre_T

    if align_done and phase == Phase.ALIGN:
        phase, t_phase = Phase.SEARCH, 0
    visible = area >= h.visible_fraction
    if phase == Phase.SEARCH:
        f_cmd = h.f_base
        search_t += dt
        amp = min(np.radians(25.0), np.radians(3.0) + h.search_rate * search_t)
        fan = fan_centre + search_dir * amp * np.sin(2 * np.pi * search_t / 5.0)
        yaw += rng.normal(0, np.radians(0.3))
        if (visible and t_phase >= 3) or search_t > 15.0:  # found, or examine what is there
            phase, t_phase = Phase.LONG_AXIS, 0
    elif phase == Phase.LONG_AXIS:
        # Turn one way, then the other, remembering where the kidney looked largest; then
        # settle there. The long axis is anatomy, so demos agree on it.
        seen_yaw = yaw if rendered_yaw is None else float(rendered_yaw)
        if t_phase == 0:
            yaw_start, best_yaw, best_area = yaw, seen_yaw, area
        elif area > best_area:
            best_area, best_yaw = area, seen_yaw  # the yaw that rendered `area`
        k = t_phase / max(h.long_axis_T, 1)
        if k < 0.35:
            target = yaw_start + h.yaw_dir * h.yaw_span * (k / 0.35)
        elif k < 0.8:
            target = yaw_start + h.yaw_dir * h.yaw_span * (1 - 2 * (k - 0.35) / 0.45)
        else:
            target = best_yaw
        yaw += float(np.clip(target - yaw, -h.yaw_rate * dt, h.yaw_rate * dt))
        if t_phase >= h.long_axis_T:
            phase, t_phase, yaw_base = Phase.CENTRE, 0, yaw
    elif phase in (Phase.CENTRE, Phase.SWEEP, Phase.SHORT_AXIS):
        if visible:
            lost = 0
            rock = float(np.clip(rock - h.rock_gain * (cx - 0.5) * np.radians(20.0),
                                 -np.radians(20), np.radians(20)))
            f_cmd = float(np.clip(f_cmd + 2.5 * (cy - h.depth_goal), 0.7 * h.f_base, h.f_max))
        elif not fan_scan:  # fanning past the kidney's edge on purpose is not losing it
            lost += 1
        if fan_scan:
            # Fan through the kidney and settle on the plane where it looked largest: the
            # central plane, through the renal sinus (the search stopped at the plane where the
            # kidney first appeared, near its edge). Same rhythm as the long-axis search.
            seen_fan = fan if rendered_fan is None else float(rendered_fan)
            if t_phase == 0:
                fan_start, best_fan, best_area = fan, seen_fan, area
            elif area > best_area:
                best_area, best_fan = area, seen_fan
            k = t_phase / max(h.fan_centre_T, 1)
            if k < 0.25:
                target = fan_start + h.fan_centre_span * (k / 0.25)
            elif k < 0.75:
                target = fan_start + h.fan_centre_span * (1 - 2 * (k - 0.25) / 0.5)
            else:
                target = best_fan
            fan += float(np.clip(target - fan, -h.yaw_rate * dt, h.yaw_rate * dt))
        if phase == Phase.CENTRE and t_phase >= h.fan_centre_T + h.centre_T:
            phase, t_phase, fan_centre, sweep_t = Phase.SWEEP, 0, fan, 0.0
        elif phase == Phase.SWEEP:
            sweep_t += dt
            # back from a short-axis excursion: turn back at the hand's pace
            yaw += float(np.clip(yaw_base - yaw, -h.yaw_rate * dt, h.yaw_rate * dt))
            fan = fan_centre + h.sweep_amp * np.sin(2 * np.pi * sweep_t / h.sweep_period)
            if h.short_axis and not short_done and t_phase > 0.4 * (T - t + t_phase):
                phase, t_phase = Phase.SHORT_AXIS, 0
        elif phase == Phase.SHORT_AXIS:
            yaw += float(np.clip(yaw_base + np.pi / 2 - yaw, -h.yaw_rate * dt,
                                 h.yaw_rate * dt))
            sweep_t += dt  # the fan keeps its rhythm through the turn
            fan = fan_centre + h.sweep_amp * np.sin(2 * np.pi * sweep_t / h.sweep_period)
            if t_phase >= h.short_T:
                short_done = True
                phase, t_phase = Phase.SWEEP, 0
        if lost > LOST_FRAMES:  # kidney lost for 1.5 s: search again from here
            phase, t_phase, search_t, fan_centre, lost = Phase.SEARCH, 0, 0.0, fan, 0
    else:  # ALIGN: vertical, light contact
        f_cmd = h.f_align

    return replace(s, phase=phase, t_phase=t_phase + 1, yaw=yaw, fan=fan, rock=rock,
                   f_cmd=f_cmd, search_t=search_t, search_dir=search_dir, yaw_start=yaw_start,
                   best_yaw=best_yaw, best_area=best_area, fan_centre=fan_centre,
                   sweep_t=sweep_t, lost=lost, yaw_base=yaw_base, short_done=short_done,
                   fan_start=fan_start, best_fan=best_fan)
