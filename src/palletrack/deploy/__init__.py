"""Deployment: the two processes of a live run and their camera input (an adapter).

- :mod:`.on_truck` -- ``palletrack run``: the controller on the truck link at 50 Hz,
  tracking in a worker process (:mod:`.tracking_process`), a live depth camera
  (:mod:`.camera`), ``--record`` (:mod:`.run_record`);
- :mod:`.truck_sim` -- ``palletrack truck-sim``: the MuJoCo world as a truck on the link,
  paced to the wall clock (its tick :mod:`.linked_truck`, report :mod:`.truck_report`), its
  depth camera published over zenoh (:mod:`.sim_camera`);
- :mod:`.ros_msgs` -- CDR ``sensor_msgs/Image``/``CameraInfo`` and rmw_zenoh key expressions;
- :mod:`.zenoh_io`, :mod:`.clock` -- zenoh sessions; the (optionally slowed) monotonic clock;
- :mod:`.proxy` -- a fault-injecting UDP proxy for testing the link between the two.

See ``docs/deploy.md``. Nothing in the core imports this package.
"""
