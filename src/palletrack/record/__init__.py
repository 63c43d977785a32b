"""Record and replay: runs as ROS 2 bags (MCAP, zstd) that Foxglove and ``ros2 bag`` open,
replay of such bags through the tracker, and Azure Kinect ``.mkv`` recordings.

This is a shell package (it imports ``rosbags``, ``av``; the ``bags``/``kinect`` extras); the
core never imports it. :mod:`.messages` owns the ``palletrack_msgs`` types, :mod:`.bag` the
writer and the simulator's :class:`~.bag.BagRecorder`, :mod:`.replay` the replay,
:mod:`.kinect` the ``.mkv`` reader.
"""
