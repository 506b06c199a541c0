"""Whole exploration missions: the local agents (agents), a mission of a global planner and a local agent
(mission), their evaluation against classic frontier exploration (evaluation) and the ROS action server that
flies them (explore_node)."""
