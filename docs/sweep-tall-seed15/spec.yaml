# Tall cartons seen by the mast camera and the guard camera (configs/mast-guard.yaml), some
# leaning on their pallet, some with a fault of the guard camera: the load check
# (docs/tracker.md, "The load check") on scenarios it was not tuned on.
# `palletrack sweep src/palletrack/configs/sweep-tall.yaml --out out/sweep-tall`
version: 1
seed: 14
runs: 160
run_time_limit_s: 1500
scenario: {fixed: tall-carton-1.2}
controller: {fixed: proposed}

parameters:
  # the mast camera and the guard camera, as in configs/mast-guard.yaml
  sensors:
    fixed:
      - {name: mast, kind: depth_camera, mount: {link: inr, xyz_m: [0.05, 0.0, 2.2], rpy_deg: [0.0, 60.0, 0.0]}}
      - {name: guard, kind: depth_camera, mount: {link: o, xyz_m: [0.45, -0.75, 1.9], rpy_deg: [0.0, 35.0, 46.0]}}
  tracker.load_check_required: {fixed: true}   # as configs/mast-guard.yaml
  sim.surface.direction: {choice: [up, down]}
  sim.floor.angle_deg: {uniform: [1.0, 5.0], digits: 2}
  # --- the load: a carton stack 0.9-1.05 m square and 1.0-1.8 m tall; half of them lean back
  sim.load.carton.size_m: {uniform: [[0.9, 0.9, 1.0], [1.05, 1.05, 1.8]], digits: 3}
  sim.load.carton.mass_kg: {uniform: [200, 800], digits: 0}
  sim.load.carton.lean_deg: {choice: [0.0, 0.0, 0.0, 0.5, 0.8, 1.2]}
  sim.load.carton.lean_start_s: {uniform: [0.5, 3.0], digits: 2}
  sim.load.carton.lean_duration_s: {uniform: [0.5, 3.0], digits: 2}
  sim.initial.pallet_clearance_m: {uniform: [0.05, 0.25], digits: 3}
  # --- sensing, as in the main sweep
  camera.rate_hz: {uniform: [5.0, 10.0], snap: physics_period}
  sim.camera.noise_sigma_m: {uniform: [0.0005, 0.004], digits: 5}
  sim.camera.noise_sigma_fraction: {uniform: [0.0, 0.002], digits: 5}
  sim.tracker_latency_s: {uniform: [0.02, 0.2], digits: 3}
  sim.sensors.fork_height_noise_m: {uniform: [0.0, 0.002], digits: 5}
  sim.sensors.reach_noise_m: {uniform: [0.0, 0.002], digits: 5}
  sim.sensors.tilt_noise_deg: {uniform: [0.0, 0.05], digits: 4}
  sim.contact.tine_friction: {uniform: [0.25, 0.6], digits: 3}

faults:                        # at most one per run: 40 % of the runs have one
  guard_dropout:               # the guard camera sends nothing for a while
    probability: 0.1
    set: {sim.faults.sensors.guard.dropout_s: {window: {start: [0.5, 4.0], length: [0.5, 3.0]}, digits: 2}}
  guard_freeze:                # it repeats its last cloud, new stamps
    probability: 0.1
    set: {sim.faults.sensors.guard.freeze_s: {window: {start: [0.5, 4.0], length: [0.5, 3.0]}, digits: 2}}
  guard_turned:                # it is turned up to 1 deg about each axis from where the config puts it
    probability: 0.1
    set: {sim.faults.sensors.guard.rpy_error_deg: {uniform: [[-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]], digits: 2}}
  guard_moved:                 # it sits up to 1 cm off along each axis
    probability: 0.1
    set: {sim.faults.sensors.guard.xyz_error_m: {uniform: [[-0.01, -0.01, -0.01], [0.01, 0.01, 0.01]], digits: 4}}
