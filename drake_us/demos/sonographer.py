"""A synthetic sonographer: left-kidney examinations driven by what the current image shows.

Each demonstration follows the paper's protocol: the probe starts held vertically on the scan site
(q_SP = identity), 3-5 s of alignment with light contact, then a freehand examination, 40-80 s in
total, recorded at 10 Hz. The examination is a feedback strategy on the current view (the
simulator's label map, as a sonographer reads the screen). Its decision logic,
``drake_us.demos.strategy.strategy_step``, is shared with the closed-loop expert
(``drake_us.systems.expert``); this module adds the hand (below) and the recording:

- SEARCH: fan (tilt about the array axis x_P) with a growing amplitude until the kidney shows;
- LONG_AXIS: rotate about the beam axis z_P, hill-climbing on the kidney's area in the image (the
  long-axis cut is the largest);
- CENTRE: rock (tilt about the elevation axis y_P) to bring the kidney to the image centre, and
  press until it sits at a comfortable depth (harder on high-BMI volunteers, capped at 25 N);
- SWEEP: fan back and forth through the organ while keeping it centred and the force steady;
  optionally a SHORT_AXIS excursion (a quarter turn and a fan sweep) before returning;
- a lost kidney sends it back to SEARCH around the current angles.

Human variability: per-demonstration timing, gains, amplitudes and force habits, physiological
tremor of orientation and force, and a slow slide of the contact point on the skin.

The recorded signals go through the sensor models of ``drake_us.demos.sensors``: the wrench the
probe applies to the patient, expressed in the sensor frame T about T's origin (friction from
sliding, torques from the contact point on the convex face), and the IMU orientation relative to the
start pose. The ground truth (pose in S, true wrench, view statistics, phase) goes to ``truth``.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from drake_us.demos.dataset import Demo
from drake_us.demos.sensors import FTSensorModel, ImuModel
from drake_us.demos.strategy import (  # Phase: re-exported (the recorded truth["phase"])
    Phase,  # noqa: F401
    initial_state,
    orientation,
    orientation_angles,
    sample_habits,
    strategy_step,
    view_stats,
)
from drake_us.geometry import quat_to_matrix

#: Distance from the F/T sensor frame T to the probe-face frame P along +z_P (m); the value of the
#: ``probe_face`` frame in ``models/urdf/probe_holder.urdf`` (a test keeps the two equal).
SENSOR_TO_FACE_M = 0.135


@dataclass(frozen=True)
class SonographerConfig:
    """Protocol and habits (ranges are sampled per demonstration).

    Durations in s, angles in degrees, forces in N, distances in m.
    """

    rate_hz: float = 10.0
    align_s: tuple[float, float] = (3.0, 5.0)
    #: total length = 40 + 40 * Beta(a, b) s: mean ~44.6 s, as 53,571 frames over 120 demos.
    duration_min_s: float = 40.0
    duration_span_s: float = 40.0
    duration_beta: tuple[float, float] = (0.6, 4.6)
    align_force_n: tuple[float, float] = (1.5, 3.5)
    max_force_n: tuple[float, float] = (20.0, 25.0)
    force_limit_n: float = 25.0
    tremor_deg: tuple[float, float] = (0.15, 0.35)
    force_tremor_n: tuple[float, float] = (0.1, 0.35)
    sweep_amplitude_deg: tuple[float, float] = (7.0, 14.0)
    sweep_period_s: tuple[float, float] = (6.0, 12.0)
    short_axis_probability: float = 0.6
    slide_std_m_per_sqrt_s: float = 0.0012
    slide_limit_m: float = 0.015
    friction: float = 0.12
    face_radius_m: float = 0.05
    face_half_angle_deg: float = 37.5
    kidney_visible_fraction: float = 0.02
    #: s of the fan-centring scan that opens the centring phase (``Habits.fan_centre_T``): fan
    #: ±12° through the kidney and settle on its largest (central) plane. 0: none, the data
    #: set's historical sonographer; the closed-loop expert's default is ``EXPERT_FAN_CENTRE_S``.
    fan_centre_s: float = 0.0
    ft: FTSensorModel = field(default_factory=FTSensorModel)
    imu: ImuModel = field(default_factory=ImuModel)


def sample_duration_s(cfg: SonographerConfig, rng: np.random.Generator) -> float:
    """Length of one demonstration (s): the protocol's 40-80 s, skewed short like the paper's
    data set (53,571 frames over 120 demonstrations at 10 Hz is a mean of 44.6 s)."""
    return float(cfg.duration_min_s + cfg.duration_span_s * rng.beta(*cfg.duration_beta))


def contact_wrench_T(q_SP: np.ndarray, normal_force_n: np.ndarray, tangential_S: np.ndarray,
                     face_radius_m: float, half_angle_rad: float,
                     sensor_to_face_m: float = SENSOR_TO_FACE_M) -> np.ndarray:
    """Wrench [T,6] the probe applies to the patient, in T about T's origin.

    The force in S is (tangential_x, tangential_y, normal) — pressing is +z_S, into the body. It
    acts at the point of the convex face (radius ``face_radius_m``, arc centred on the face centre)
    that is deepest along z_S, clipped to the face's ends.
    """
    R = quat_to_matrix(q_SP)                                    # [T,3,3] R_SP
    f_S = np.concatenate([tangential_S, normal_force_n[:, None]], axis=1)
    f_P = np.einsum("tji,tj->ti", R, f_S)                       # R_SP^T f_S
    z_S_in_P = R[:, 2, :]                                       # row 2 of R_SP = e_z(S) in P
    theta = np.arctan2(-z_S_in_P[:, 0], z_S_in_P[:, 2])         # rock angle seen by the arc
    phi = np.clip(-theta, -half_angle_rad, half_angle_rad)
    c_P = np.stack([face_radius_m * np.sin(phi), np.zeros_like(phi),
                    face_radius_m * (np.cos(phi) - 1.0)], axis=1)
    r_T = c_P + np.array([0.0, 0.0, sensor_to_face_m])          # from T's origin, T ∥ P
    return np.concatenate([f_P, np.cross(r_T, f_P)], axis=1)


class SyntheticSonographer:
    """Runs demonstrations on one patient through an ultrasound simulator.

    ``simulator.render(q_SP, p_SP, force_N) -> (image, labels)`` is called once per recorded frame
    with the true pose and force; the strategy reads only the returned label map, as a sonographer
    reads the screen.
    """

    def __init__(self, simulator, kidney_labels, bmi: float,
                 config: SonographerConfig | None = None):
        self.sim = simulator
        self.kidney_labels = np.asarray([int(k) for k in kidney_labels])
        self.bmi = float(bmi)
        self.cfg = config or SonographerConfig()

    def demonstrate(self, volunteer: int, demo: int, seed: int,
                    duration_s: float | None = None,
                    start_pose_S: tuple[np.ndarray, np.ndarray] | None = None) -> Demo:
        """One demonstration, seeded by ``seed``.

        ``start_pose_S``: ``(q_SP (w, x, y, z), p_SP (m))``, where the probe starts (a
        placement, ``drake_us.demos.placements``): it aligns there, and the examination starts
        from its angles (``orientation_angles``, the search fanning about its tilt) and slides
        about its contact point, as the closed-loop expert starts from the measured pose. None:
        the protocol's vertical start on the scan site (with a 2° yaw jitter), the benchmark's.
        """
        cfg = self.cfg
        rng = np.random.default_rng(seed)
        dt = 1.0 / cfg.rate_hz
        if duration_s is None:
            duration_s = sample_duration_s(cfg, rng)
        h = sample_habits(cfg, rng, self.bmi, duration_s)
        T = h.total_T
        yaw0 = rng.normal(0, np.radians(2.0))
        fan0 = rock0 = 0.0
        p0 = np.zeros(3)
        if start_pose_S is not None:
            q_start, p_start = (np.asarray(a, dtype=np.float64) for a in start_pose_S)
            if q_start.shape != (4,) or p_start.shape != (3,) or not (
                    np.all(np.isfinite(q_start)) and np.all(np.isfinite(p_start))):
                raise ValueError(f"demonstrate: start_pose_S must be finite (q (4,), p (3,)), "
                                 f"got shapes {q_start.shape}, {p_start.shape}")
            yaw0, fan0, rock0 = orientation_angles(q_start / np.linalg.norm(q_start))
            p0 = p_start
        force = 0.5
        xy = np.zeros(2)
        trem = np.zeros(3)
        state = initial_state(h, yaw=yaw0, search_dir=1.0 if rng.random() < 0.5 else -1.0,
                              fan=fan0, rock=rock0)
        state = replace(state, fan_centre=fan0)

        images = np.empty((T, 224, 224), np.uint8)
        q_true = np.empty((T, 4))
        p_true = np.empty((T, 3))
        f_n = np.empty(T)
        stats = np.empty((T, 3))
        phases = np.empty(T, np.int8)
        label_hist = None
        view = (0.0, 0.0, 0.5)

        for t in range(T):
            # ---- act on what the previous frame showed
            state = strategy_step(state, view, t, t >= h.align_T, h, dt, rng)
            phase, yaw, fan, rock, f_cmd = state.phase, state.yaw, state.fan, state.rock, \
                state.f_cmd

            # ---- the hand: first-order force response, tremor, slow slide on the skin
            force += (f_cmd - force) * (1 - np.exp(-dt / 0.4))
            trem = 0.6 * trem + rng.normal(0, h.tremor * 0.8, 3)
            xy = np.clip(xy + rng.normal(0, cfg.slide_std_m_per_sqrt_s * np.sqrt(dt), 2),
                         -cfg.slide_limit_m, cfg.slide_limit_m)
            f_now = float(np.clip(force + rng.normal(0, h.f_tremor), 0.0, cfg.force_limit_n))
            # (in ALIGN fan and rock are the start's: 0 from the vertical start)
            q = orientation(yaw + trem[0], fan + trem[1], rock + trem[2])
            p = p0 + np.array([xy[0], xy[1], 0.0])

            img, labels = self.sim.render(q, p, f_now)
            images[t] = img
            view = view_stats(labels, self.kidney_labels)
            counts = np.bincount(labels.ravel(), minlength=16) / labels.size
            if label_hist is None:
                label_hist = np.empty((T, counts.size), np.float32)
            label_hist[t] = counts[: label_hist.shape[1]]
            q_true[t], p_true[t], f_n[t], stats[t], phases[t] = q, p, f_now, view, phase

        # ---- the recorded signals
        vel = np.gradient(p_true[:, :2], dt, axis=0)
        tangential = cfg.friction * f_n[:, None] * np.tanh(vel / 0.004)
        w_true = contact_wrench_T(q_true, f_n, tangential, cfg.face_radius_m,
                                  np.radians(cfg.face_half_angle_deg))
        wrench = cfg.ft.measure_sequence(w_true, dt, rng)
        quat = cfg.imu.measure_sequence(q_true, rng)
        time = np.arange(T) * dt
        return Demo(
            volunteer=volunteer, demo=demo, images=images, quat=quat, wrench=wrench, time=time,
            rate_hz=cfg.rate_hz, source="synthetic",
            truth={"q_SP": q_true, "p_SP": p_true, "wrench": w_true, "normal_force": f_n,
                   "kidney_fraction": stats[:, 0], "kidney_centroid": stats[:, 1:],
                   "phase": phases, "label_fractions": label_hist},
            attrs={"seed": int(seed)},
        ).validate()
