# sensors preset (issue 14): the mast camera and a depth camera on the chassis, right of the
# pallet and in front of the mast, looking up at the pallet's front face (docs/tracker.md,
# "Several sensors"). Both take the intrinsics of camera:. The first is the reference sensor.
# Use: palletrack simulate tall-carton-1.8 --config src/palletrack/configs/two-sensors.yaml
sensors:
  - name: mast
    kind: depth_camera
    mount: {link: inr, xyz_m: [0.05, 0.0, 2.2], rpy_deg: [0, 60, 0]}
  - name: chassis
    kind: depth_camera
    mount: {link: o, xyz_m: [0.45, -0.75, 0.40], rpy_deg: [0, -25, 46]}
