"""The controller's typed settings: the scenario's ``controller:`` section (SI units).

``ScanControllerConfig`` (control period, force lead) holds ``MpcConfig`` (the QP's horizon,
time constants, weights and OSQP settings, with ``ContactEstimatorConfig``), ``SupervisorConfig``
(phases, the force limit, the F/T and image staleness limits) and ``TargetFilterConfig`` (smoothing
of the policy's targets). Each limit is defined once, here, and read from here by everything that
needs it (the MPC's force cap is the supervisor's limit less its margin; the hardware watchdog's
F/T and video staleness are the supervisor's ``ft_timeout`` and ``image_timeout``).

Plain mutable dataclasses with types pydrake's ``yaml_load_typed`` reads (this module deliberately
does not use ``from __future__ import annotations``). ``validate()`` checks the ranges; it runs on
construction and again after a scenario is loaded.
"""

import dataclasses as dc
import typing

import numpy as np


@dc.dataclass
class ContactEstimatorConfig:
    """Prior, bounds and forgetting of the stiffness estimator (SI units)."""

    #: Prior stiffness k₀ (N/m). Abdominal soft tissue under a probe: roughly 300–5000 N/m.
    stiffness_prior: float = 1500.0
    #: Prior standard deviation of k (N/m).
    stiffness_prior_std: float = 1000.0
    #: Prior damping b₀ (N·s/m).
    damping_prior: float = 20.0
    #: Prior standard deviation of b (N·s/m).
    damping_prior_std: float = 20.0
    #: Prior standard deviation of the offset c (N); c₀ is re-seeded at every contact onset.
    offset_prior_std: float = 5.0
    #: Bounds on k (N/m).
    stiffness_bounds: list[float] = dc.field(default_factory=lambda: [100.0, 20000.0])
    #: Bounds on b (N·s/m).
    damping_bounds: list[float] = dc.field(default_factory=lambda: [0.0, 300.0])
    #: Forgetting factor λ per sample, in (0, 1]. 0.99 at 100 Hz remembers about 1 s.
    forgetting: float = 0.99
    #: Standard deviation of the force measurement (N).
    noise_std: float = 0.2
    #: Samples with fz below this are treated as out of contact and not used (N).
    contact_threshold: float = 0.5

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Raises ValueError naming the invalid fields."""
        checks = {
            "stiffness_prior": self.stiffness_prior > 0,
            "stiffness_prior_std": self.stiffness_prior_std > 0,
            "damping_prior": self.damping_prior >= 0,
            "damping_prior_std": self.damping_prior_std > 0,
            "offset_prior_std": self.offset_prior_std > 0,
            "stiffness_bounds": len(self.stiffness_bounds) == 2
            and 0 < self.stiffness_bounds[0] <= self.stiffness_bounds[1],
            "damping_bounds": len(self.damping_bounds) == 2
            and 0 <= self.damping_bounds[0] <= self.damping_bounds[1],
            "forgetting": 0 < self.forgetting <= 1,
            "noise_std": self.noise_std > 0,
            "contact_threshold": self.contact_threshold >= 0,
        }
        bad = [name for name, ok in checks.items() if not ok]
        if bad:
            raise ValueError(f"ContactEstimatorConfig: invalid {', '.join(bad)}: {self}")


@dc.dataclass
class MpcConfig:
    """Horizon, reference time constants, weights and solver settings (SI units).

    The control period and the force limit are not here: they are the controller's
    (``ScanControllerConfig.period_s``) and the supervisor's (``SupervisorConfig.force_limit``,
    ``force_margin``), given to ``HybridForceOrientationMpc`` when it is built.
    """

    #: Number of horizon intervals N.
    horizon_steps: int = 4
    #: Length of the horizon intervals after the first (s).
    horizon_dt: float = 0.06
    #: The force constraint uses ``stiffness_safety_factor · k̂`` (conservative when the tissue is
    #: stiffer than estimated).
    stiffness_safety_factor: float = 1.25
    #: Time constants of the references (s).
    force_time_constant: float = 0.15
    orientation_time_constant: float = 0.2
    tangential_time_constant: float = 0.1
    #: Orientation error larger than this (rad) is tracked toward along the same axis with this
    #: magnitude per solve (keeps the linearisation honest).
    max_orientation_error: float = 0.35
    #: Per-axis limit on the probe's angular velocity in S (rad/s).
    max_orientation_rate: float = 0.5
    #: Limit on the probe's speed along its axis (m/s); ``step`` can lower it per call.
    max_normal_speed: float = 0.03
    #: Outward speed (m/s) the plan may use while the force constraint demands a retreat (the
    #: predicted force would pass the cap within the horizon), whatever ``max_normal_speed``
    #: is: a patient who jolts towards the probe (a cough, 15 mm in 0.1 s) is followed out.
    max_retreat_speed: float = 0.3
    #: Limit on the change of the probe's commanded axial speed from one tick to the next, as an
    #: acceleration (m/s²; null: none). The first interval's normal-speed row is bounded to the
    #: last command's speed ± this · period (always admitting a stop, so the QP stays feasible;
    #: lifted in retreat mode and in velocity mode). The force loop's gain at the tick rate is
    #: far above the contact model's: a step of the axial speed loads the sensor with the probe's
    #: inertia and the arm's step response, and at a 10 ms plant step the loop turns bang-bang
    #: between the speed limits at half the tick rate (docs/scan.md, "Force chatter").
    max_normal_acceleration: typing.Optional[float] = None  # noqa: UP045 - pydrake's loader
    #: Remove the probe's inertial load from the axial force reading before the force loop uses
    #: it: fz − m·a, with m the mass of the probe frame's body in the controller's arm model
    #: (what hangs below the F/T sensor) and a the probe face's axial acceleration over the tick
    #: before last, from the measured joint velocities (J v differenced over one period; the F/T
    #: sample read at a tick was taken one tick earlier, over the interval that ended there).
    #: The reaction at the sensor carries m·a as well as the contact force; at a 10 ms plant
    #: step the loop's own speed changes make that load a force the MPC's contact model does
    #: not hold, and the loop chatters (docs/scan.md, "Force chatter"). The supervisor's force
    #: checks (over-force, contact lost) keep the raw reading.
    probe_inertia_compensation: bool = False
    #: The force *bound* (never the cost) extrapolates over the horizon the rate at which the
    #: measured force rises beyond what the probe's own inward motion explains (the patient
    #: moving in): the least-squares slope of the last 4 readings less the probe's inward speed
    #: times the bound's stiffness, when above ``safety_rate_threshold`` (N/s; null disables).
    #: The plan then backs off before a fast-rising force reaches the cap, instead of one
    #: measurement after. The rate is held, decaying with ``safety_rate_hold_s`` (s), through
    #: the readings of the retreat itself (the probe's inertia loads the sensor). 200 N/s: a
    #: cough (0.15 m/s) on the cohort's flanks gives 250–700 N/s; breathing under 30 N/s.
    safety_rate_threshold: typing.Optional[float] = 200.0  # noqa: UP045 - pydrake's loader
    safety_rate_hold_s: float = 0.1
    #: A force rise is counted only while the reading is at least this (N): below it the
    #: force-cap room alone bounds the plan. The reading of a probe that backs out fast swings
    #: by ±10 N from its own inertia (below ~6 N here); counted as rises, those swings held the
    #: retreat mode and the probe backed away from the patient for good (a 60 s scan of
    #: volunteer 7: 0.68 m away, no fault, docs/reliability.md).
    safety_rate_min_force: float = 10.0
    #: The force bound's stiffness is ``stiffness_safety_factor · max(k̂, this)`` (N/m): the
    #: estimate alone can sit far below the tissue's (breathing moves the force without the
    #: probe moving), and a low k̂ lets the plan push in; 3000 N/m is the stiff end of the
    #: cohort's flank (1100–3100 N/m, docs/reliability.md).
    constraint_stiffness_floor: float = 3000.0
    #: Fraction of the model's joint velocity limits that the plan may use.
    velocity_limit_scale: float = 0.8
    #: Velocity limit for joints whose model declares none (rad/s).
    default_velocity_limit: float = 1.0
    #: Distance kept from the model's joint position limits (rad).
    joint_limit_margin: float = 0.03
    #: Cost weights: per N², rad², m², (m/s)², (rad/s)², (rad/s)², rad².
    w_force: float = 1.0
    w_orientation: float = 3.0e3
    w_tangential: float = 3.0e5
    w_normal_velocity: float = 2.5e5
    w_velocity: float = 1.0e-2
    w_smooth: float = 1.0e-2
    w_posture: float = 1.0e-2
    #: Slack penalty on the force limit: linear (per N) and quadratic (per N²).
    slack_l1: float = 1.0e4
    slack_l2: float = 1.0e3
    #: Plan from the previous command instead of the measured ``q`` (command-space integration):
    #: a position loop that lags, or deflects under the contact force, then still reaches the
    #: targets (the measured errors are integrated into the command). The command may lead the
    #: measured position by at most ``max_command_lead`` (rad per joint).
    integrate_commands: bool = True
    max_command_lead: float = 0.05
    #: Of that lead, the part that presses the face into the skin when the arm catches up is
    #: bounded: inward along the probe axis at most ``max_axial_lead`` (m) and tilting the face
    #: (about x_P, y_P) at most ``max_tilt_lead`` (rad); the joint lead is scaled down to meet
    #: both. An arm that stops following (lost commands) then resumes with a bounded jump.
    max_axial_lead: float = 0.004
    max_tilt_lead: float = 0.02
    #: The force constraint counts the commanded-but-not-yet-reached motion into the patient
    #: (the command's lead along the probe axis, as far as the measured inward speed explains it
    #: over at most this time, s): a lagging position loop otherwise overshoots the cap on stiff
    #: tissue. A static lead (joints deflected by the contact force) does not move, so it is not
    #: counted.
    max_position_lag: float = 0.15
    #: Output ``tau_ff = J_vᵀ (n · f̂z)``, the joint torque that statically produces the predicted
    #: normal force; zeros otherwise (the driver's position loop alone makes the force).
    feedforward_torque: bool = False
    #: Offset-free tracking: the one-tick force prediction error, divided by the period and
    #: low-pass filtered with this gain per tick (0 disables), is extrapolated over the horizon
    #: as a force ramp (N/s) — a moving patient (breathing) is seen as such a ramp.
    disturbance_gain: float = 0.1
    #: Bound on that disturbance rate (N/s).
    max_disturbance_rate: float = 100.0
    #: Prior, bounds and forgetting of the contact estimator.
    contact: ContactEstimatorConfig = dc.field(default_factory=ContactEstimatorConfig)
    #: QP solver: "daqp" (dense dual active-set, exact to 1e-6; about 5x faster than OSQP
    #: through Drake on this QP, benchmarks/bench_tick.py) or "osqp" (ADMM through Drake's
    #: ``MathematicalProgram``, warm-started, to the tolerances below).
    qp_solver: str = "daqp"
    #: DAQP's iteration cap (active-set changes); the QP needs 2-30.
    daqp_iter_limit: int = 1000
    #: OSQP tolerances, iteration cap, initial ADMM step ``rho`` and termination-check interval.
    #: rho = 0.01 (OSQP default 0.1) and checking every 5 iterations cut the median iteration
    #: count from 125 to 40 on the benchmark (benchmarks/bench_control.py).
    osqp_eps_abs: float = 1.0e-4
    osqp_eps_rel: float = 1.0e-4
    osqp_max_iter: int = 2000
    osqp_rho: float = 0.01
    osqp_check_termination: int = 5

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Raises ValueError naming the invalid fields."""
        positive = [
            "horizon_dt", "stiffness_safety_factor",
            "force_time_constant", "orientation_time_constant", "tangential_time_constant",
            "max_orientation_error", "max_orientation_rate", "max_normal_speed",
            "max_retreat_speed", "constraint_stiffness_floor",
            "velocity_limit_scale", "default_velocity_limit", "w_force", "w_orientation",
            "w_tangential", "w_normal_velocity", "w_velocity", "slack_l1", "slack_l2",
            "osqp_eps_abs", "osqp_eps_rel", "osqp_rho",
        ]  # fmt: skip
        bad = [n for n in positive if not (np.isfinite(getattr(self, n)) and getattr(self, n) > 0)]
        nonneg = (
            "w_smooth", "w_posture", "joint_limit_margin", "max_command_lead", "max_position_lag",
            "max_axial_lead", "max_tilt_lead"
        )  # fmt: skip
        bad += [n for n in nonneg if getattr(self, n) < 0]
        if self.horizon_steps < 1:
            bad.append("horizon_steps")
        if not 0 <= self.disturbance_gain <= 1 or self.max_disturbance_rate < 0:
            bad.append("disturbance_gain/max_disturbance_rate")
        if (self.safety_rate_threshold is not None and not self.safety_rate_threshold >= 0) \
                or not self.safety_rate_hold_s >= 0 or not self.safety_rate_min_force >= 0:
            bad.append("safety_rate_threshold/safety_rate_hold_s/safety_rate_min_force")
        if self.max_normal_acceleration is not None and not self.max_normal_acceleration > 0:
            bad.append("max_normal_acceleration (> 0 or null)")
        if self.osqp_max_iter < 1 or self.osqp_check_termination < 1:
            bad.append("osqp_max_iter")
        if self.qp_solver not in ("daqp", "osqp"):
            bad.append(f"qp_solver ({self.qp_solver!r}; 'daqp' or 'osqp')")
        if self.daqp_iter_limit < 1:
            bad.append("daqp_iter_limit")
        if self.stiffness_safety_factor < 1:
            bad.append("stiffness_safety_factor (< 1)")
        if bad:
            raise ValueError(f"MpcConfig: invalid {', '.join(bad)}")
        self.contact.validate()


@dc.dataclass
class SupervisorConfig:
    """Thresholds and durations (N, m/s, s)."""

    #: Hard safety limit on the normal force (N): the supervisor faults above it and the MPC
    #: constrains its plan below ``force_limit − force_margin``.
    force_limit: float = 25.0
    #: The MPC's margin below the limit; policy force targets are clipped to limit − margin.
    force_margin: float = 3.0
    #: Normal force that declares contact in APPROACH (N).
    contact_force: float = 2.0
    #: APPROACH descends along the probe axis at ``approach_speed · (1 − fz / approach_force)``
    #: (m/s, N): full speed in free space, slowing as the force builds.
    approach_speed: float = 0.01
    approach_force: float = 3.0
    approach_timeout: float = 20.0
    #: Normal force held while aligning (N) and for how long (s).
    align_force: float = 5.0
    align_duration: float = 4.0
    #: Scan length (s); ``None``: until ``stop`` is requested.
    scan_duration: typing.Optional[float] = None  # noqa: UP045 - read by pydrake's loader
    #: Contact is lost when fz < contact_lost_force for contact_lost_time (N, s).
    contact_lost_force: float = 0.5
    contact_lost_time: float = 0.2
    #: Maximum age of the F/T reading and of the image (s). The one home of these limits: the
    #: hardware watchdog and drivers read them from here (``drake_us.station.hardware``).
    ft_timeout: float = 0.05
    image_timeout: float = 0.3
    #: An F/T reading whose six values repeat exactly for this long (s) is a stuck sensor
    #: (STALE_FT): a live sensor's noise never repeats them. null: not checked (noise-free
    #: test sensors); the scan controller's default is 0.1 s (``ScanControllerConfig``).
    ft_stuck_time: typing.Optional[float] = None  # noqa: UP045 - read by pydrake's loader
    #: Largest tilt of a policy's orientation target in SCAN: the angle between the beam axis
    #: z_P and the scan frame's z_S (deg). A target beyond it is rotated back along the great
    #: circle to the limit, its turn about the beam kept (``limit_tilt``); null: not limited.
    #: The demonstrations tilt the beam at most 35° (``placements_fc.h5``, docs/examination.md);
    #: a relative skill that integrates a biased rotation otherwise lays the probe on its side.
    max_tilt_deg: typing.Optional[float] = None  # noqa: UP045 - read by pydrake's loader
    hold_duration: float = 0.5
    retract_speed: float = 0.02
    retract_clear_time: float = 0.5
    retract_timeout: float = 5.0

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Raises ValueError naming the invalid fields."""
        values = {k: v for k, v in self.__dict__.items() if v is not None}
        bad = [k for k, v in values.items() if not (np.isfinite(v) and v >= 0)]
        if not 0 < self.contact_lost_force < self.contact_force <= self.align_force:
            bad.append("contact_lost_force < contact_force <= align_force")
        if not self.contact_force < self.approach_force:
            bad.append("contact_force < approach_force")
        if not self.align_force < self.force_limit - self.force_margin:
            bad.append("align_force < force_limit - force_margin")
        if self.ft_stuck_time is not None and not self.ft_stuck_time > 0:
            bad.append("ft_stuck_time (> 0 or null)")
        if self.max_tilt_deg is not None and not 0 < self.max_tilt_deg < 90:
            bad.append("max_tilt_deg (in (0, 90) deg or null)")
        if bad:
            raise ValueError(f"SupervisorConfig: invalid {', '.join(bad)}")


@dc.dataclass
class TargetFilterConfig:
    """Time constants (s) and rate caps (rad/s, N/s) of the target smoothing."""

    orientation_time_constant: float = 0.3
    max_orientation_rate: float = 0.25
    force_time_constant: float = 0.4
    max_force_rate: float = 2.0

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Raises ValueError naming the invalid fields."""
        bad = [k for k, v in self.__dict__.items() if not (np.isfinite(v) and v > 0)]
        if bad:
            raise ValueError(f"TargetFilterConfig: {', '.join(bad)} must be positive and finite")


@dc.dataclass
class ScanControllerConfig:
    """The scenario's ``controller:`` section: rates and the configs of the pieces (SI units)."""

    #: Control period (s); also the MPC's first horizon interval.
    period_s: float = 0.01
    #: First tick (s). Sampling just after the F/T sensor (which samples at multiples of its
    #: period) reads the reading of this instant instead of the previous period's: Drake
    #: evaluates all events of one instant from the state before any of them.
    offset_s: float = 0.0
    #: The MPC's defaults except: a 0.05 s force reference (the default 0.15 s gives a 0.45 s
    #: closed-loop force time constant on the station; 0.05 s gives about 0.15 s without
    #: overshoot); the feed-forward torque on (the driver's position loop then need not
    #: deflect to make the contact force; the station's driver runs position_and_torque); and
    #: no disturbance-ramp estimate (on the breathing station it fed bursts of bang-bang normal
    #: velocity; off, the scan-phase force RMSE fell from 0.55 to 0.46 N on volunteer 13 and
    #: from 1.73 to 0.38 N on volunteer 23; docs/scan.md).
    #: And a stiffness estimate of at least 800 N/m (the cohort's flanks are 1100–3100 N/m):
    #: with the generic 100 N/m bound, breathing in closed loop (the force changes while the
    #: probe holds still) drove k̂ to the bound on stiff volunteers (21: 3100 N/m) and the MPC
    #: limit-cycled at ±2.5 N (docs/reliability.md).
    mpc: MpcConfig = dc.field(default_factory=lambda: MpcConfig(
        force_time_constant=0.05, feedforward_torque=True, disturbance_gain=0.0,
        contact=ContactEstimatorConfig(stiffness_bounds=[800.0, 20000.0])))
    #: Feed-forward lead on the smoothed force target in SCAN (s): the MPC is asked for
    #: ``fz + force_lead_s · dfz/dt`` so that it does not lag a ramping target by about that
    #: long; ``target_fz`` (and the force-tracking metric) is the smoothed target itself.
    force_lead_s: float = 0.15
    #: The supervisor's defaults, with the stuck-F/T check on (0.1 s: 10 samples at 100 Hz).
    supervisor: SupervisorConfig = dc.field(
        default_factory=lambda: SupervisorConfig(ft_stuck_time=0.1))
    target_filter: TargetFilterConfig = dc.field(default_factory=TargetFilterConfig)

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Raises ValueError naming the invalid fields."""
        if not (np.isfinite(self.force_lead_s) and 0 <= self.force_lead_s <= 1.0):
            raise ValueError(f"ScanControllerConfig: force_lead_s must be in [0, 1] s, got "
                             f"{self.force_lead_s}")
        if not (np.isfinite(self.offset_s) and 0 <= self.offset_s < self.period_s):
            raise ValueError(f"ScanControllerConfig: offset_s must be in [0, period_s), got "
                             f"{self.offset_s}")
        if not (np.isfinite(self.period_s) and self.period_s > 0):
            raise ValueError(f"ScanControllerConfig: period_s must be positive, got "
                             f"{self.period_s}")
        if not 0 <= self.supervisor.force_margin < self.supervisor.force_limit:
            raise ValueError("ScanControllerConfig: supervisor.force_margin must be in "
                             "[0, force_limit)")
        self.mpc.validate()
        self.supervisor.validate()
        self.target_filter.validate()
