"""The learning side of mav_explore: the environment and its rules, preprocessing and the auto-encoder, networks,
replay, learner, training and its reports, the teacher and the peers, and the learner's graph (transitions,
checkpoints, the policy server; env_node, trainer_node, policy_server_node). Importing it registers MavExplore-v0
with Gymnasium."""
from gymnasium.envs.registration import register

register(id="MavExplore-v0", entry_point="mav_explore_rl.env:MavExploreEnv")
