# Scan station, full simulation (loaded by drake_us.station.load_scenario("sim")).
# Everything SI. Fields and units: drake_us/station/scenario.py; choices: docs/station.md.
volunteer: 13
random_seed: 0
simulation_duration_s: 60.0
plant_config:
  # 10 ms, with the controller's probe inertia compensation and axial acceleration limit
  # (controller.mpc below): without them the 100 Hz force loop chatters against a 10 ms step
  # (the probe's inertial load in the F/T reading) and 5 ms was needed; with both, 10 ms tracks
  # force as 5 ms did at 1.5x the speed, the examination's scores as at 5 ms within their
  # resolution (docs/station.md "Speed", docs/examination.md, 2026-12-25).
  time_step: 0.01
  contact_model: hydroelastic_with_fallback
  discrete_contact_approximation: lagged
  contact_surface_representation: polygon
arm_collisions: true
iiwa_driver:
  hand_model_name: ""
  control_mode: position_and_torque
  ext_joint_filter_tau: 0.01
  lcm_bus: default
  # the period at which the simulated driver differentiates the position command: the
  # controller's (at 5 ms a 10 ms command staircase makes the arm ring at 100 Hz)
  lcm_status_period: 0.01
patient:
  torso_length_m: 0.40
  # chord sag hint^2/(8R) = 0.09 mm at R = 0.14 m
  resolution_hint_m: 0.01
  hunt_crossley_dissipation_s_per_m: 5.0
  friction: 0.2
  breathing:
    enabled: true
    amplitude_m: 0.004
    period_s: 4.0
    stiffness_n_per_m: 200000.0
    damping_n_s_per_m: 2000.0
    torso_mass_kg: 8.0
probe:
  image_rate_hz: 10.0
ft_sensor:
  rate_hz: 100.0
  resolution: [0.0125, 0.0125, 0.025, 0.00075, 0.00075, 0.00075]
  noise_std: [0.02, 0.02, 0.04, 0.0008, 0.0008, 0.0008]
  bias_drift_std: [0.002, 0.002, 0.004, 0.0001, 0.0001, 0.0001]
meshcat:
  enabled: true
  publish_period_s: 0.04
  show_contact_forces: true
  show_image: true
  image_grid: 56
  html_path: ""
  # the view opens on the probe and a scanner monitor (the live image, 0.36 m, beside the patient)
  camera_on_probe: true
  camera_offset_m: [0.9, -0.3, 0.4]
  monitor: true
  monitor_width_m: 0.36
  monitor_offset_m: [0.0, 0.38, 0.2]
  monitor_grid: 112
  monitor_min_force_N: 2.0
lcm_buses:
  default:
    lcm_url: "memq://"
# The scan controller (drake_us/control/config.py; choices and measurements: docs/scan.md).
# Every limit is defined here once: the MPC's force cap is force_limit - force_margin, and on
# hardware the drivers' and the watchdog's F/T and video staleness are ft_timeout/image_timeout.
controller:
  period_s: 0.01
  force_lead_s: 0.15
  mpc:
    # the F/T reading less the probe's inertial load (mass from the arm model, acceleration
    # from the measured joint velocities): the 10 ms plant step tracks without chatter
    probe_inertia_compensation: true
    # m/s²: the commanded axial speed moves by at most 1 cm/s per tick (in force mode; retreat
    # exempt): without it the expert's hardest presses overshoot the 25 N limit at 10 ms
    max_normal_acceleration: 1.0
    force_time_constant: 0.05
    feedforward_torque: true
    disturbance_gain: 0.0
  supervisor:
    force_limit: 25.0
    force_margin: 3.0
    contact_force: 2.0
    approach_speed: 0.01
    approach_force: 3.0
    approach_timeout: 20.0
    align_force: 5.0
    align_duration: 4.0
    scan_duration: 60.0
    contact_lost_force: 0.5
    contact_lost_time: 0.2
    ft_timeout: 0.05
    image_timeout: 0.3
    hold_duration: 0.5
    retract_speed: 0.02
    retract_clear_time: 0.5
    retract_timeout: 5.0
  target_filter:
    orientation_time_constant: 0.3
    max_orientation_rate: 0.25
    force_time_constant: 0.4
    max_force_rate: 2.0
# The learned skill (drake_us/systems/config.py): the shipped examination skill (the best on the
# examination benchmark, docs/examination.md); "default" (or "") is the paper's image-only GMM.
skill:
  model: examination
  encoder_offset_s: 0.002
  policy_offset_s: 0.004
  torch_threads: 1
