# The thesis' Table 3.1 (gamma, learning rate, buffer, exploration fraction, train frequency, batch, target update);
# what the table leaves out follows Stable-Baselines 2's DQN defaults, which the thesis trained with (learning
# starts after 1,000 steps, PER alpha 0.6 and beta0 0.4, final epsilon 0.02, gradient norm clipped at 10), with
# its prioritized replay, double Q and dueling heads; epsilon-greedy exploration, one-step returns, a constant
# learning rate, one Q-value per action. Every learner setting the preset fixes is listed, so that a change of
# the defaults (mav_explore_rl/learner_config.py) does not change it: the network (pool, centre, hidden) is the
# one this preset has trained since pooling came, the pooled window alone. Left out: what it does not use
# (sigma0 without noisy nets, v_min and v_max with one atom, demo_* without demonstrations) and total_steps,
# which `mav-explore train` sets to the run's steps.
# mav-explore train --preset thesis   |   trainer_node --ros-args --params-file config/trainer_thesis.yaml
trainer_node:
  ros__parameters:
    gamma: 0.99
    learning_rate: 0.0005
    learning_rate_final_fraction: 1.0
    buffer_size: 1000000
    exploration_fraction: 0.2
    exploration_initial_eps: 1.0
    exploration_final_eps: 0.02
    train_freq: 10
    batch_size: 32
    target_update: 500
    learning_starts: 1000
    prioritized: true
    alpha: 0.6
    beta0: 0.4
    double: true
    dueling: true
    noisy: false
    n_step: 1
    atoms: 1
    max_grad_norm: 10.0
    observation: thesis
    mask_refused: true
    pool: 4
    centre: false
    hidden: 128
