"""The states of a map cell, numbered as mav_explore_msgs/LocalMap numbers them; every module takes them from here."""
UNKNOWN, FREE, OCCUPIED = 0, 1, 2
