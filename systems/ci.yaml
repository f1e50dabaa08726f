# Scan station for CI and tests: a few seconds of simulation in a few seconds of CPU.
# Same physics as sim.yaml with a coarser step and mesh, a slower F/T rate, no Meshcat.
volunteer: 13
random_seed: 0
simulation_duration_s: 3.0
plant_config:
  time_step: 0.005
  contact_model: hydroelastic_with_fallback
  discrete_contact_approximation: lagged
  contact_surface_representation: polygon
# only the probe face touches the patient: no per-step narrow phase for the arm's links
arm_collisions: false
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
  # chord sag hint^2/(8R) = 0.35 mm at R = 0.14 m
  resolution_hint_m: 0.02
  hunt_crossley_dissipation_s_per_m: 5.0
  friction: 0.2
  breathing:
    enabled: false
probe:
  image_rate_hz: 10.0
ft_sensor:
  rate_hz: 50.0
  bias_drift_std: [0.002, 0.002, 0.004, 0.0001, 0.0001, 0.0001]
meshcat:
  enabled: false
lcm_buses:
  default:
    lcm_url: "memq://"
controller:
  supervisor:
    scan_duration: 3.0
