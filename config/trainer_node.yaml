# trainer_node parameters (defaults): the learner fed over ROS by env_node actors (send_transitions:=true).
# trainer_node --ros-args --params-file config/trainer_node.yaml   (or a preset: config/trainer_thesis.yaml)
trainer_node:
  ros__parameters:
    # the learner: LearnerConfig's fields and defaults, the network `mav-explore train` trains
    gamma: 0.99
    learning_rate: 0.0001
    learning_rate_final_fraction: 1.0  # share of the rate it falls to, linearly, over total_steps (1: constant)
    batch_size: 32
    buffer_size: 200000        # transitions; ~4 KB each (2 bit-packed channels; the trail redrawn)
    learning_starts: 5000      # environment steps before the first update
    train_freq: 4              # environment steps (over all actors) per update
    target_update: 2000        # environment steps between target syncs
    total_steps: 500000        # what the epsilon, beta and learning-rate schedules are spread over
    exploration_fraction: 0.1
    exploration_initial_eps: 1.0
    exploration_final_eps: 0.02
    double: true
    dueling: true
    noisy: true
    sigma0: 0.5
    prioritized: true
    alpha: 0.6
    beta0: 0.4
    n_step: 3
    atoms: 1                   # 51: C51
    v_min: -50.0
    v_max: 50.0
    max_grad_norm: 10.0
    observation: thesis        # or extended
    mask_refused: true
    pool: 4                    # the window as 0.8 m cells
    centre: true               # and its centre at full resolution beside them
    hidden: 128
    demo_margin: 0.8           # DQfD's expert margin
    demo_weight: 1.0           # DQfD's weight of the large-margin loss
    # the node
    output: ""                 # folder for checkpoint.pt and model.pt ("" = none written)
    publish_every: 100         # updates between weight publications on policy_weights
    checkpoint_every: 25000    # environment steps between checkpoints (0: only at exit)
    actors: 8                  # most env_nodes whose transitions are taken
    frames: 4                  # frames per stacked observation
    submap_size: 128           # cells per side of the actors' submaps
    resolution: 0.2            # m per cell of the actors' submaps (the trails are redrawn in them)
    seed: 0
    torch_threads: 1
    device: cpu                # cuda on a GPU learner host
    no_reverse: true           # the actors mask the move back (env_node's rules): its models say so
    trail_steps: 100           # poses of the path trail in the actors' frames (env_node's rules; 0: none)
    no_revisit_steps: 30       # the actors mask the moves back to their last poses (env_node's rules; 0: none)
