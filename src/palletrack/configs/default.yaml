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
  withdraw_speed_m_s: 0.10
  withdraw_kp: 2.0              # 1/s, height error to lift velocity during withdrawal
  clear_margin_m: 0.10          # tips past the pallet's near face by this: done
  max_invalid_frames: 5
  stale_timeout_s: 0.5
  max_roll_deg: 2.0
  timeout_s: 120.0

sim: {}
