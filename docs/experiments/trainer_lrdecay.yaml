# Ablation of the default preset: the learning rate falls linearly from 1e-4 to 1e-5 over the run's steps
# (learning_rate_final_fraction 0.1), against the fall of rooms coverage after 25 k steps of a constant rate.
trainer_node:
  ros__parameters:
    gamma: 0.99
    learning_rate: 0.0001
    learning_rate_final_fraction: 0.1
    buffer_size: 200000
    train_freq: 4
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
