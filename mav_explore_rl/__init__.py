"""The learning side of mav_explore: environment, preprocessing, auto-encoder (and, as they land, networks,
replay, learner, planners, evaluation). Importing it registers MavExplore-v0 with Gymnasium."""
from gymnasium.envs.registration import register

register(id="MavExplore-v0", entry_point="mav_explore_rl.env:MavExploreEnv")
