# Scan station on hardware: MakeScanStation builds drake_us.station.hardware (the `hardware:`
# section below selects it) with the simulated station's port names. Everything SI.
# Fields: drake_us/station/scenario.py and drake_us/hardware/config.py; docs/hardware.md.
#
# As shipped, the addresses are those of the mock hardware on loopback:
#   .venv/bin/python sims/mock_hardware.py --scenario systems/hardware.yaml &
#   .venv/bin/python sims/run_scan.py --scenario systems/hardware.yaml ...
# For the real arm, sensor and scanner change the LCM URL (the iiwa driver's network), the
# Net F/T host (192.168.1.1 by default), its counts per force/torque (netftapi2.xml), the
# mounting, the calibration file, the video source and crop, and register scan_frame_W.
#
# The simulation fields below configure the mock's simulated station (sims/mock_hardware.py
# reads this same file): ci.yaml's 5 ms step (the scan MPC's force loop chatters above 5 ms,
# docs/scan.md) and coarse torso mesh, no arm collisions, breathing on; it keeps real time
# beside the controller process on a 2-core machine.
volunteer: 13
random_seed: 0
simulation_duration_s: 60.0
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
  lcm_bus: iiwa
patient:
  torso_length_m: 0.40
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
  bias_drift_std: [0.002, 0.002, 0.004, 0.0001, 0.0001, 0.0001]
meshcat:
  enabled: false
lcm_buses:
  default:
    lcm_url: "memq://"
  # The arm's bus between processes; ttl=0 keeps what we send on this host. What we receive
  # comes from the interface the kernel routes the group to: on the robot PC pin it to loopback
  # (ip route add 239.241.129.93/32 dev lo) and set hardware.lcm_scope: loopback
  # (docs/hardware.md, Network setup).
  iiwa:
    lcm_url: "udpm://239.241.129.93:20186?ttl=0"
hardware:
  arm:
    status_channel: IIWA_STATUS
    command_channel: IIWA_COMMAND
    command_period_s: 0.005
    wait_for_status_s: 20.0
    retract_distance_m: 0.05
    retract_duration_s: 2.0
  ft:
    protocol: netft
    netft:
      host: 127.0.0.1
      port: 49152
      # the interface wired to the sensor (e.g. 192.168.1.100); "" = the one routed to host
      # (here loopback). Never 0.0.0.0.
      local_host: ""
      # ATI's default with force in N and torque in N m (the sensor's cfgcpf / cfgcpt)
      counts_per_force: 1000000
      counts_per_torque: 1000000
      restart_after_s: 0.25
    R_TS: [[1, 0, 0], [0, 1, 0], [0, 0, 1]]
    sign: 1
    # from `drake-us ft-calibrate`; "" = none (the mock then serves the contact wrench as is)
    calibration_path: ""
    poll_rate_hz: 500
  video:
    source: "http://127.0.0.1:18089/stream.mjpg"
    crop: [600, 200, 720, 640]
    rate_hz: 10
    reconnect_after_s: 1.0
  watchdog:
    # The mock's streams come from a Python process sharing the CPU with the controller: on the
    # loaded 2-core sandbox (load average ~10) F/T gaps of 0.1 s and controller stalls of 0.3 s
    # were seen, hence 0.5 s (a real iiwa / Net F/T link can be held to 0.02-0.05 s). The F/T
    # and video limits are controller.supervisor.ft_timeout / image_timeout below.
    arm_status_timeout_s: 0.5
    startup_grace_s: 3.0
    latch: true
    rate_hz: 100
  # empty: the scan site of the simulated volunteer (the mock's); on a real patient register it
  scan_frame_W: []
  # host: warn at start-up if the LCM group is not routed through loopback; loopback: refuse;
  # network: a remote iiwa driver (ttl > 0 allowed)
  lcm_scope: host
# One home for the staleness limits: the F/T driver, the video capture, the watchdog and the
# supervisor all use these (0.5 s / 1.0 s for the mock on a loaded machine, see watchdog above).
controller:
  supervisor:
    scan_duration: 60.0
    ft_timeout: 0.5
    image_timeout: 1.0
