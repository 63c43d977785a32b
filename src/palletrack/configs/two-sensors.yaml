# sensors preset (issue 14): the mast camera and a depth camera on the chassis, right of the
# pallet and in front of the mast, looking up at the pallet's front face (docs/tracker.md,
# "Several sensors"). Both take the intrinsics of camera:. The first is the reference sensor.
# It cannot check a tall load for a lean (docs/tracker.md, "The load check"): a load over
# tracker.load_check_required_above_m (1.0 m) is refused at start unless that key is null.
# Use: palletrack simulate tall-carton-1.8 --config src/palletrack/configs/two-sensors.yaml \
#        --set tracker.load_check_required_above_m=null    # a rigid load, unchecked
sensors:
  - name: mast
    kind: depth_camera
    mount: {link: inr, xyz_m: [0.05, 0.0, 2.2], rpy_deg: [0, 60, 0]}
  - name: chassis
    kind: depth_camera
    mount: {link: o, xyz_m: [0.45, -0.75, 0.40], rpy_deg: [0, -25, 46]}
