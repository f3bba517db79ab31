"""Recorders: capture or simulate omnidirectional frames and odometry into ROS 2 MCAP logs."""
