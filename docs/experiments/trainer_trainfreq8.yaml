# Ablation of the default preset: an update every 8 steps instead of every 4 (a replay ratio of 4 sampled
# transitions per environment step instead of 8): half the learner's cost per step, for throughput.
# mav-explore train   |   trainer_node --ros-args --params-file config/trainer_default.yaml
trainer_node:
  ros__parameters:
    gamma: 0.99
    learning_rate: 0.0001
    buffer_size: 200000
    train_freq: 8
    batch_size: 32
    target_update: 2000
    learning_starts: 5000
    prioritized: true
    alpha: 0.6
    beta0: 0.4
    double: true
    dueling: true
    noisy: true
    sigma0: 0.5
    n_step: 3
    atoms: 1
    max_grad_norm: 10.0
    pool: 4
    centre: true
