# sensors preset (issue 14): the mast camera and a 32-beam spinning LiDAR on the chassis,
# right of the pallet and behind the mast's front, looking up at the pallet's front
# (docs/tracker.md, "Several sensors"; the mount of tests/test_track_multi.py). The first
# is the reference sensor.
# It cannot check a tall load for a lean (docs/tracker.md, "The load check"): a load over
# tracker.load_check_required_above_m (1.0 m) is refused at start unless that key is null.
# Use: palletrack simulate tall-carton-1.8 --config src/palletrack/configs/mast-lidar.yaml \
#        --set tracker.load_check_required_above_m=null    # a rigid load, unchecked
sensors:
  - name: mast
    kind: depth_camera
    mount: {link: inr, xyz_m: [0.05, 0.0, 2.2], rpy_deg: [0, 60, 0]}
  - name: lidar
    kind: lidar
    mount: {link: o, xyz_m: [-0.3, -0.75, 0.40], rpy_deg: [0, -25, 30]}
    lidar:
      # 32 beams evenly from -22.5 to +22.5 deg
      vertical_angles_deg: [-22.5, -21.048, -19.597, -18.145, -16.694, -15.242, -13.79, -12.339,
                            -10.887, -9.435, -7.984, -6.532, -5.081, -3.629, -2.177, -0.726,
                            0.726, 2.177, 3.629, 5.081, 6.532, 7.984, 9.435, 10.887,
                            12.339, 13.79, 15.242, 16.694, 18.145, 19.597, 21.048, 22.5]
      horizontal_resolution_deg: 0.35
      range_m: [0.3, 60.0]
      noise_sigma_m: 0.01
      rate_hz: 10
