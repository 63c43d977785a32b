# sensors preset (issue 14): the mast camera and a depth camera high on the chassis (on the
# overhead guard's right post, 1.9 m up, looking forward and down at the pallet's side):
# it sees the deck's side strip beside a tall load at every lift height, which is what the
# load check needs (docs/tracker.md, "The load check"). The first is the reference sensor.
# Use: palletrack simulate tall-carton-1.8 --config src/palletrack/configs/mast-guard.yaml
sensors:
  - name: mast
    kind: depth_camera
    mount: {link: inr, xyz_m: [0.05, 0.0, 2.2], rpy_deg: [0, 60, 0]}
  - name: guard
    kind: depth_camera
    mount: {link: o, xyz_m: [0.45, -0.75, 1.9], rpy_deg: [0, 35, 46]}
# the guard camera is there for the load check: a load that leaves it no deck to check by
# (one that covers the pallet) does not start; false unloads it on the mast camera's word
tracker:
  load_check_required: true
