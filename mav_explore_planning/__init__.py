"""Geometry on the known map, ROS-free: the lattice of the robot's own moves (lattice), frontiers and their
blacklist (frontiers), the global planners (planners) and the safety shield (shield)."""
