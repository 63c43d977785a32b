# palletrack built-in defaults: a reach truck, an Azure Kinect (NFOV unbinned) on top of
# the inner mast, and a JIS T11 pallet (1100 x 1100 x 144 mm, double-faced, two-way).
# Lengths in metres (keys end in _m), angles in degrees (keys end in _deg), masses in kg.
# Frames: o = chassis origin on the ground (x forward, y left, z up). Positive tilt lowers
# the fork tips; a surface rising away from the truck needs a negative tilt.

truck:
  reach_base_x_m: 0.30          # x of the reach carriage frame (rch) in o at reach = 0
  reach_range_m: [0.0, 0.60]
  fork_height_range_m: [0.0, 2.50]   # height of the tines' top surface at the heel, tilt 0
  tilt_range_deg: [-6.0, 6.0]
  heel_x_m: 0.20                # x of the fork heel (tines' top surface at the carriage) in rch
  tilt_axis_from_heel_m: [-0.05, -0.12]  # (x, z) of the tilt hinge relative to the heel, fork frame
  mast:
    breakpoint_m: 0.20          # fork height where the inner mast starts to rise (free lift)
    slopes: [0.0, 0.5]          # inner-mast travel per unit fork travel, below / above it
  camera_mount:                 # camera optical frame C in the inner-mast frame inr
    xyz_m: [0.05, 0.0, 2.20]
    pitch_down_deg: 60.0        # 0 = looking forward, 90 = straight down
    roll_deg: 0.0
    yaw_deg: 0.0
  tines:
    length_m: 1.07
    width_m: 0.12
    thickness_m: 0.045
    spacing_m: 0.50             # centre to centre, symmetric about y = 0

camera:                         # Microsoft Azure Kinect, NFOV unbinned
  width_px: 640
  height_px: 576
  hfov_deg: 75.0
  vfov_deg: 65.0
  depth_range_m: [0.5, 3.86]
  rate_hz: 30.0
  focal_px: null                # a calibrated unit's [fx, fy] px (null: from the fields of view)
  principal_point_px: null      # its [cx, cy] px (null: centred); a real K4A: ~[332.8, 348.8]

pallet:                         # JIS T11
  length_m: 1.10                # along the tines (x of the fork frame)
  width_m: 1.10
  height_m: 0.144
  deck_thickness_m: 0.022
  fork_opening_m: 0.100
  mass_kg: 25.0
  heel_gap_m: 0.01              # from the fork heel to the pallet's near face when carried

tracker:
  num_points: 7000              # reference points kept after random downsampling
  min_points: 500               # fewer points in a crop than this: cannot track
  seed: 0
  crop_above_top_m: 1.00        # the box's height above the pallet's top surface
  crop_below_top_m: 0.03        # and its depth below it
  crop_margin_m: 0.05           # horizontal margin around the pallet footprint
  num_threads: 2
  num_measured_points: 5000     # points of each frame registered onto the reference (README: why fewer)
  track_margin_m: 0.05          # update crop: the reference's bounding box (pallet frame) grown by this
  denoise_jump_m: 0.02          # edge-aware 3x3 depth smoothing of organized clouds (0: off)
  denoise_min_support: 5        # of 9 pixels within the jump, else dropped (flying pixels)
  registration_type: PLANE_ICP  # PLANE_ICP or GICP (README "Tracker" says why)
  locked_dofs: [y, yaw]         # pallet DoFs held at the prediction (unobservable from above); [] = small_gicp 6-DoF
  coarse_max_correspondence_m: 0.10  # first ICP stage: pulls the reference in from the prediction
  fine_max_correspondence_m: 0.03    # second stage: rejects floor, flying pixels, unseen surfaces
  robust_scale_m: 0.01          # Geman-McClure scale of the second stage (constrained solver)
  coarse_num_points: 1500       # points the first stage uses (0 = all; constrained solver)
  max_iterations: 50            # per stage
  rotation_epsilon_deg: 0.002   # stop when the last update rotates less than this ...
  translation_epsilon_m: 2.0e-5 # ... and translates less than this: 50x tighter than small_gicp's defaults
  num_neighbors: 20             # for normals/covariances
  min_fitness: 0.5              # share of measured points near the registered reference
  max_correction_m: 0.30        # a larger correction than this is a divergence
  max_correction_deg: 15.0
  warm_start: true              # start ICP from the last valid correction (else the prediction alone)

controller:
  tilt_threshold_deg: 0.25      # |pallet - fork angle| above this: re-aim the tilt
  lower_speed_m_s: 0.05
  withdraw_speed_m_s: 0.10      # truck reverses at this constant speed
  withdraw_kp: 2.0              # 1/s, height error to lift velocity during withdrawal
  clear_margin_m: 0.10          # tips past the pallet's near face by this: done
  release_extra_descent_m: 0.015  # keep lowering this far after the limit switch turns off
  max_descent_m: 0.40           # lowered this far with the switch still on: halt
  stall_timeout_s: 3.0          # commanded down, fork moved < stall_min_motion_m in this time,
  stall_min_motion_m: 0.003     #   switch still on: halt (the chain cannot push the fork down)
  alternate_tilt_and_height: false  # hold the lift while the tilt moves (staircase)
  tilt_settle_deg: 0.1          # tilt within this of its reference counts as settled
  aligned_frames_required: 2    # consecutive aligned frames (after release, fork still) to withdraw
  max_invalid_frames: 5         # consecutive invalid tracking frames before a halt
  unjudged_timeout_s: 5.0       # the load check must judge and cannot: the fork stops and waits this long, then halts
  stale_timeout_s: 0.5          # no truck state for this long: halt
  camera_timeout_s: 1.0         # no camera frame for this long while tracking is needed: halt
  max_roll_deg: 2.0             # |pallet - fork roll| beyond this: halt (the fork cannot roll)
  witness_height_m: 0.03        # tracker says the pallet rests this far above the fork...
  witness_release_m: 0.003      # or the switch says released, but the tracker's height offset
                                #   stays below this while aligning,
  witness_timeout_s: 1.5        # ...for this long: halt (the sensors disagree)
  timeout_s: 120.0
  max_frame_age_s: 0.5          # a frame older than this on arrival is rejected; nor is an estimate from one used
  align_timeout_s: 15.0         # aligning for longer than this: halt
  limit_switch_debounce_s: 0.1  # the switch must keep a new value this long to count (soft contacts chatter)
  withdraw_distance_tolerance_m: 0.05  # withdrawal bound: what the tines and clear_margin_m need, plus this
  withdraw_time_factor: 1.5     # time bound = factor * distance bound / withdraw_speed_m_s + 2 s
  odometry_stall_timeout_s: 0.6 # drive commanded but odometry not advancing for this long: halt
  odometry_speed_tolerance: 0.5 # odometry faster than (1 + this) * commanded speed: halt
  withdraw_drag_halt_m: 0.004   # tracking sees the pallet follow the fork by more than this while withdrawing: halt
  withdraw_odometry_disagreement_m: 0.03  # the pallet's apparent motion and odometry differ by more: halt
  withdraw_odometry_drift: 0.005  # odometry may be off by this fraction of the travel: both limits grow by it
  state_history_s: 1.0          # truck states kept to interpolate the state at a frame's stamp
  state_smoothing_s: 0.2        # reach, fork height at a frame: a line through the readings within this (0: interpolated)
  start_settle_s: 0.6           # the fork stands still this long before the start frame; its state: lines through these readings
  mode: paper                   # paper | fast (camera-rate tracking: faster descent and withdrawal)
  fast:
    lower_speed_m_s: 0.15       # while the pallet is carried well above the surface
    slow_clearance_m: 0.08      # measured pallet-surface clearance below this: lower_speed_m_s
    withdraw_speed_m_s: 0.40    # at most, after the first withdraw_slow_distance_m, while tracking is fresh
    withdraw_slow_distance_m: 0.05  # withdrawn at withdraw_speed_m_s first: a drag starts there
    pretilt: true               # tilt the fork to the measured surface during the descent
    surface_max_age_s: 0.3      # an older surface measurement is not used
    contact_speed_max_m_s: 0.05 # near contact: lower_speed_m_s x (tracking Hz / 5 Hz), at most this;
                                # the lift's lag carries the fork on by speed x lag after the switch
                                # opens (docs/controller.md: 0.10 drove tilted tips into the pocket)
    withdraw_per_frame_m: 0.015 # fast withdrawal: at most this far per tracking estimate
    settle_window_s: 0.6        # withdraw only once the pallet's pitch has settled over this window:
    settle_max_change_deg: 0.02 #   its two halves' means differ by at most this (a sprung bed sinks on)

sim:                            # MuJoCo dynamics simulator (palletrack.sim); README "Simulator"
  physics_hz: 600               # physics step 1/600 s: 50 Hz control and 5/10/15/30 Hz camera divide it
  control_hz: 50                # controller (and env.step) rate
  truck_state_hz: 50            # truck state (ForkState) rate, like the paper's UDP link
  settle_s: 4.0                 # physics run before t = 0 (contacts, suspension, cabbages settle), at most
  min_settle_s: 0.5             # at least
  settle_speed_m_s: 0.005       # settled once the pallet, cabbages and bed move slower than this for 0.2 s
  touchdown_force_n: 10.0       # the pallet has touched down once the surface pushes back this hard
  contact:
    integrator: discrete        # implicit in position: stiff servos pressing on contacts stay stable
    cone: elliptic              # the default pyramidal cone let pallets creep on slopes
    impratio: 10.0
    solver: Newton
    solver_iterations: 100
    solver_tolerance: 1.0e-8
    solref_time_s: 0.01         # soft-contact time constant (>= 2 physics steps)
    tine_solref_time_s: 0.03    # at 0.01-0.02 a light pallet's edge chattered on a descending tine
    tine_friction: 0.4          # steel on dry wood
    surface_friction: 0.5       # wooden pallet on a steel truck bed / concrete slab
    load_friction: 0.6          # cabbages on each other and on the cage
    ground_friction: 0.8
  lift:                         # PD servo through a chain: pulls up, cannot push down
    kp_n_per_m: 1.0e6
    kv_n_s_per_m: 4.0e4
    time_constant_s: 0.3        # command-to-motion lag (first-order)
    max_pull_n: 4.0e4
    max_push_n: 0.0             # chain: only gravity lowers the carriage
    max_speed_m_s: 0.3
    deadband_m_s: 0.002
    carriage_mass_kg: 120.0
  tilt:                         # PD servo on the tilt hinge
    kp_nm_per_rad: 5.0e6
    kv_nm_s_per_rad: 1.0e4
    joint_damping_nm_s_per_rad: 4.0e4
    armature_kg_m2: 20.0
    time_constant_s: 0.3
    max_torque_nm: 3.0e4
    max_rate_deg_s: 3.0
    deadband_deg: 0.05
  reach:
    kp_n_per_m: 2.0e5
    kv_n_s_per_m: 2.0e4
    max_force_n: 2.0e4
    mass_kg: 150.0
  drive:                        # chassis velocity servo
    kv_n_s_per_m: 1.0e5
    time_constant_s: 0.3
    max_force_n: 1.5e4
    max_speed_m_s: 1.0
    chassis_mass_kg: 2500.0
  limit_switch:
    zone_length_m: 0.15         # touch zone on each tine's top, from the heel
    threshold_n: 20.0
  pallet_model:                 # JIS T11 double-faced, two-way: boards and stringers
    top_boards: 7
    top_board_width_m: 0.10
    bottom_boards: 3
    bottom_board_width_m: 0.12
    stringer_width_m: 0.10
  load:
    kind: carton                # none | carton | cabbage_cage
    carton:
      size_m: [1.0, 1.0, 0.5]
      mass_kg: 500.0
    cage:
      size_m: [1.0, 1.0, 0.8]
      wall_thickness_m: 0.01
      mass_kg: 40.0
      cabbages: 36
      cabbage_semi_axes_m: [0.10, 0.095, 0.085]
      cabbage_mass_kg: 2.0
      size_jitter: 0.1
  surface:
    kind: floor                 # floor (fixed slab) | bed (truck bed on its suspension)
    direction: up               # up: rises away from the truck (fork needs negative tilt); down: falls away
    near_edge_x_m: 0.55         # near edge, x in o at the start (chassis_x_m = 0)
  floor:
    angle_deg: 4.0
    height_m: 0.30              # at the near edge
    length_m: 2.0
    width_m: 2.4
    thickness_m: 0.10
  bed:
    height_m: 1.0               # surface height above the ground when level
    width_m: 2.4
    length_m: 7.0
    thickness_m: 0.10
    mass_kg: 800.0
    hinge_offset_m: 0.6         # landing centre to hinge, horizontally
    hinge_depth_m: 0.3          # hinge below the bed's surface
    angle_with_loads_deg: 3.0   # with the loads below on it
    angle_with_pallet_deg: 4.0  # once our pallet and its load rest on it too
    load_mass_kg: 500.0
    load_size_m: [1.1, 1.1, 1.0]
    load_y_m: [-1.3, 1.3, 2.6]
    calibration_mass_kg: null   # mass the spring is computed for; null = our pallet + its load
    damping_ratio: 0.7
    range_deg: 10.0
  camera:
    backend: auto               # auto (renderer, else ray casting) | renderer | raycast
    raycast_threads: 2
    noise_sigma_m: 0.0015       # depth noise sigma = 1.5 mm + 0.1 % of depth
    noise_sigma_fraction: 0.001
    invalid_fraction: 0.002     # pixels dropped at random
    nfov_mask: false            # true: pixels outside the NFOV hexagon invalid (configs/k4a-noise.yaml)
  sensors:
    fork_height_noise_m: 0.0005
    reach_noise_m: 0.0005
    tilt_noise_deg: 0.02
    odometry_noise_fraction: 0.01
    odometry_slip_fraction: 0.0
  initial:
    pallet_clearance_m: 0.15
    tilt_deg: 0.0
    reach_m: 0.10
    chassis_x_m: 0.0
  tracker_latency_s: 0.03       # estimate ready this long after its frame (sim time; ~3x the tracker's median here); null = the measured compute time (then results depend on the machine's load)
  faults:                       # injected by the simulator, all off; times are sim seconds from the run's start
    odometry_freeze_at_s: null  # reported odometry stops changing from this time
    odometry_scale: 1.0         # reported travel = true travel * scale
    limit_switch_stuck: null    # null | "on" | "off" (quote them: bare on/off are YAML booleans, also accepted)
    limit_switch_stuck_at_s: 0.0
    camera_dropout_s: null      # [start, end]: no frames
    camera_freeze_s: null       # [start, end]: the same image repeated with new stamps
    camera_latency_s: 0.0       # a frame captured at t arrives at t + latency, stamped t
    state_dropout_s: null       # [start, end]: no truck state
    state_clock_offset_s: 0.0   # added to the truck's own stamps (ForkState.truck_stamp) only
    tilt_sensor_bias_deg: 0.0   # added to the reported tilt
    # calibration errors the controller does not know about (the world is built with them)
    camera_pitch_error_deg: 0.0 # true camera mount pitched down by this much more
    camera_xyz_error_m: [0.0, 0.0, 0.0]  # true camera mount offset (inner-mast frame)
    mast_slope_error: 0.0       # true inner-mast slopes = truck.mast.slopes * (1 + this)
    pallet_offset_m: [0.0, 0.0] # pallet placed [dx further out along the tines, dy to the left]
    pallet_yaw_deg: 0.0         # and turned about z by this
    sensors: {}                 # per sensor of sensors: by name: {dropout_s, freeze_s, xyz_error_m, rpy_error_deg}

link:                           # deployment: truck link and live camera (palletrack.deploy, docs/deploy.md)
  command_timeout_s: 0.2        # truck side: no valid command for this long -> stop lift and drive, hold tilt
  zenoh_port: 7447              # the depth camera's zenoh TCP port on the truck (truck-sim listens, run connects)
  domain_id: 0                  # ROS domain id in the rmw_zenoh key expressions
  image_topic: /camera/depth/image_raw
  info_topic: /camera/depth/camera_info
