"""ROS 1 and ROS 2 bags (sqlite3 or MCAP) into this project's dataset format, one bag per
demonstration: ``rvaf import rosbag``. Needs the ``rosbag`` extra (``rosbags``, pure Python; no
ROS install). ``mapping`` says which topics are what, ``images`` decodes images and camera
infos, ``transforms`` answers tf lookups, ``importer`` aligns everything by time with the bridge
recorder's rule and writes the episode (docs/ARCHITECTURE.md, "ROS bags in")."""
