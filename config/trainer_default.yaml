# The tuned default (measured against the thesis preset in the README): noisy nets instead of epsilon-greedy,
# 3-step returns, a smaller learning rate, more updates per step, a slower target and a 200k buffer; the
# window pooled to 0.8 m cells with its centre at full resolution beside it (networks.py). These are the
# LearnerConfig defaults (mav_explore_rl/learner_config.py), so this preset changes nothing.
# mav-explore train   |   trainer_node (no parameter file: the same defaults)
trainer_node:
  ros__parameters: {}
