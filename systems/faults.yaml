# Scan station for the fault campaign (drake-us faults): ci.yaml's fast physics (5 ms step,
# coarse torso mesh, only the probe face in contact) with sim.yaml's breathing and 100 Hz F/T,
# read as fresh as on hardware, and a short scan: 1.5 s align, 8 s scan. Faults are drawn per run (drake_us/faults/campaign.py);
# a run's own scenario, faults included, is written with its results when it violates the limit.
volunteer: 13
random_seed: 0
simulation_duration_s: 20.0
plant_config:
  time_step: 0.005
  contact_model: hydroelastic_with_fallback
  discrete_contact_approximation: lagged
  contact_surface_representation: polygon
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
    enabled: true
    amplitude_m: 0.004
    period_s: 4.0
probe:
  image_rate_hz: 10.0
ft_sensor:
  rate_hz: 100.0
meshcat:
  enabled: false
lcm_buses:
  default:
    lcm_url: "memq://"
controller:
  # Read the F/T sample of the same instant (the simulated sensor samples at 0, 10, 20 ms ...):
  # as fresh as the 1 kHz Net F/T on hardware. sim.yaml's 0 reads the previous, 10 ms old,
  # sample, which delays every force reaction by one tick (docs/reliability.md).
  offset_s: 0.001
  supervisor:
    align_duration: 1.5
    scan_duration: 8.0
faults: []
