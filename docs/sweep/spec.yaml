# The default sweep of `palletrack sweep` (palletrack/sweep/spec.py describes the format).
# Run i's draw depends only on (seed, i). Every key is a config key (`palletrack config`);
# each run is `palletrack simulate <scenario> --controller C --seed N --set key=value ...`.
version: 1
seed: 0
runs: 500
run_time_limit_s: 900          # wall clock per run; a run still going then is killed: outcome "error"

# the base scenario: its overrides come first, the drawn ones on top (they replace all of
# flat-carton's surface, load, camera rate and initial state)
scenario: {fixed: flat-carton}
controller: {choice: [proposed, none], weights: [3, 1]}

parameters:
  # --- the proposed controller in the paper's mode or the fast one (issue 12); the report
  # lists them as "proposed" and "proposed-fast", both held to the proposed controller's targets
  controller.mode: {choice: [paper, fast], when: {controller: proposed}}

  # --- surface: fixed slab or truck bed on its suspension, rising (up) or falling (down) away
  sim.surface.kind: {choice: [floor, bed], weights: [3, 2]}
  sim.surface.direction: {choice: [up, down]}
  sim.floor.angle_deg: {uniform: [0.0, 6.0], digits: 2, when: {sim.surface.kind: floor}}
  # a bed leans this much under the loads already on it ...
  sim.bed.angle_with_loads_deg: {uniform: [0.0, 5.5], digits: 2, when: {sim.surface.kind: bed}}
  # ... and sinks this much further under ours: up to 7 deg, beyond the +-6 deg tilt range
  # (infeasible runs, where the right outcome is a halt)
  sim.bed.angle_with_pallet_deg:
    {uniform: [0.3, 1.5], plus: sim.bed.angle_with_loads_deg, digits: 2, when: {sim.surface.kind: bed}}

  # --- load
  sim.load.kind: {choice: [none, carton, cabbage_cage], weights: [2, 4, 3]}
  sim.load.carton.mass_kg: {uniform: [100, 1000], digits: 0, when: {sim.load.kind: carton}}
  sim.load.cage.cabbage_mass_kg: {uniform: [1.0, 3.0], digits: 2, when: {sim.load.kind: cabbage_cage}}

  # --- contact
  sim.contact.tine_friction: {uniform: [0.25, 0.6], digits: 3}
  sim.contact.surface_friction: {uniform: [0.3, 0.8], digits: 3}

  # --- start: pallet clearance above the surface
  sim.initial.pallet_clearance_m: {uniform: [0.05, 0.25], digits: 3}

  # --- camera: 5-30 Hz, moved to the nearest rate whose period is whole physics steps (600 Hz)
  camera.rate_hz: {uniform: [5.0, 30.0], snap: physics_period}
  sim.camera.noise_sigma_m: {uniform: [0.0005, 0.004], digits: 5}
  sim.camera.noise_sigma_fraction: {uniform: [0.0, 0.002], digits: 5}
  sim.camera.invalid_fraction: {uniform: [0.0, 0.02], digits: 4}
  # a fixed tracker latency (sim seconds) per run: with the measured compute time the
  # outcome would depend on the machine's load, and local and ray runs could differ
  sim.tracker_latency_s: {uniform: [0.02, 0.2], digits: 3}

  # --- truck state noise
  sim.sensors.fork_height_noise_m: {uniform: [0.0, 0.002], digits: 5}
  sim.sensors.reach_noise_m: {uniform: [0.0, 0.002], digits: 5}
  sim.sensors.tilt_noise_deg: {uniform: [0.0, 0.05], digits: 4}
  sim.sensors.odometry_noise_fraction: {uniform: [0.0, 0.03], digits: 4}

  # --- hydraulics: from the simulated truck's to the real one's (paper-truck-*)
  sim.tilt.deadband_deg: {uniform: [0.03, 0.1], digits: 3}
  sim.tilt.time_constant_s: {uniform: [0.2, 0.5], digits: 2}
  sim.lift.time_constant_s: {uniform: [0.2, 0.5], digits: 2}

# At most one fault per run: `probability` is the share of runs with that fault (15 x 0.025:
# 37.5 % of the runs have one). Times are simulated seconds from the run's start (the
# descent starts at 0, withdrawal typically 8-20 s in).
faults:
  odometry_freeze:
    probability: 0.025
    set: {sim.faults.odometry_freeze_at_s: {uniform: [0.0, 25.0], digits: 2}}
  odometry_over_report:
    probability: 0.025
    set: {sim.faults.odometry_scale: {uniform: [1.1, 1.5], digits: 3}}
  odometry_under_report:
    probability: 0.025
    set: {sim.faults.odometry_scale: {uniform: [0.5, 0.9], digits: 3}}
  limit_switch_stuck_on:
    probability: 0.025
    set:
      sim.faults.limit_switch_stuck: {fixed: "on"}
      sim.faults.limit_switch_stuck_at_s: {uniform: [0.0, 20.0], digits: 2}
  limit_switch_stuck_off:
    probability: 0.025
    set:
      sim.faults.limit_switch_stuck: {fixed: "off"}
      sim.faults.limit_switch_stuck_at_s: {uniform: [0.0, 20.0], digits: 2}
  camera_dropout:
    probability: 0.025
    set: {sim.faults.camera_dropout_s: {window: {start: [0.0, 20.0], length: [0.5, 5.0]}, digits: 2}}
  camera_freeze:
    probability: 0.025
    set: {sim.faults.camera_freeze_s: {window: {start: [0.0, 20.0], length: [0.5, 5.0]}, digits: 2}}
  camera_latency:
    probability: 0.025
    set: {sim.faults.camera_latency_s: {uniform: [0.05, 0.4], digits: 3}}
  state_dropout:
    probability: 0.025
    set: {sim.faults.state_dropout_s: {window: {start: [0.0, 20.0], length: [0.2, 3.0]}, digits: 2}}
  state_clock_offset:
    probability: 0.025
    set: {sim.faults.state_clock_offset_s: {uniform: [-1000.0, 1000.0], digits: 2}}
  tilt_sensor_bias:
    probability: 0.025
    set: {sim.faults.tilt_sensor_bias_deg: {uniform: [-1.0, 1.0], digits: 3}}
  # calibration errors the controller does not know about
  camera_pitch_error:
    probability: 0.025
    set: {sim.faults.camera_pitch_error_deg: {uniform: [-2.0, 2.0], digits: 3}}
  camera_xyz_error:
    probability: 0.025
    set: {sim.faults.camera_xyz_error_m: {uniform: [[-0.03, -0.03, -0.03], [0.03, 0.03, 0.03]], digits: 4}}
  mast_slope_error:
    probability: 0.025
    set: {sim.faults.mast_slope_error: {uniform: [-0.05, 0.05], digits: 4}}
  pallet_placement:
    probability: 0.025
    set:
      sim.faults.pallet_offset_m: {uniform: [[0.0, -0.03], [0.10, 0.03]], digits: 4}
      sim.faults.pallet_yaw_deg: {uniform: [-3.0, 3.0], digits: 2}
