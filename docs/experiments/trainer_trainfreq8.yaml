# Ablation of the default preset: an update every 8 steps instead of every 4 (a replay ratio of 4 sampled
# transitions per environment step instead of 8): half the learner's cost per step, for throughput.
trainer_node:
  ros__parameters:
    train_freq: 8
