"""The missions' ROS interface: explore_node's action, service and topics (relative names, so a namespace gives
each robot its own), taken by the node and by every client (the demo's action client among them) from here."""
from __future__ import annotations

EXPLORE_ACTION = "explore"
PAUSE_SERVICE = "pause_exploration"
PATH_TOPIC = "exploration_path"
MARKERS_TOPIC = "exploration_markers"
