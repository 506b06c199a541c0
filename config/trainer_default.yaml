# The tuned default (measured against the thesis preset in the README): noisy nets instead of epsilon-greedy,
# 3-step returns, a smaller learning rate, more updates per step, a slower target and a 200k buffer; the
# window pooled to 0.8 m cells with its centre at full resolution beside it (networks.py).
# mav-explore train   |   trainer_node --ros-args --params-file config/trainer_default.yaml
trainer_node:
  ros__parameters:
    gamma: 0.99
    learning_rate: 0.0001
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
