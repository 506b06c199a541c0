# Ablation of the default preset: an update every step instead of every 4 (a replay ratio of 32 sampled
# transitions per environment step instead of 8, as data-efficient Rainbow does in its 100 k-step regime).
trainer_node:
  ros__parameters:
    train_freq: 1
