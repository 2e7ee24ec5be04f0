"""Our messages in other tools' shapes: Foxglove's well-known schemas (the export and the
live server) and ROS 2 messages (rosbag2 export). :mod:`vrc.interop.scene` is the one
conversion; the writers and the server only carry its output."""
