"""Exploration missions, ROS-free: plans on the lattice of the robot's own moves (lattice), frontiers and their
blacklist (frontiers), the global planners (planners), the local agents (agents), whole missions (mission) and
their evaluation against classic frontier exploration (evaluation)."""
