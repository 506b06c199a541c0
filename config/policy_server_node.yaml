# policy_server_node parameters (defaults). ros2 run mav_explore policy_server_node --ros-args --params-file config/policy_server_node.yaml
policy_server_node:
  ros__parameters:
    checkpoint: shipped        # policy at start: shipped (the package's model), a model.pt, or none (wait for trainer_node)
    frames: 4                  # frames per stacked observation (the environment's)
    submap_size: 128           # cells per side of the submaps served
    wall_threshold: 230.0      # colour below which a known cell is a wall (the environment's)
    trail_steps: 100           # poses of the robot's path drawn in each frame (the environment's; 0: none)
    drive: false               # true: follow the mapper's step_result and publish its next action
    mapper_namespace: ""       # the mapper to drive ("" = this node's namespace)
    torch_threads: 1
    noise_seed: 0              # seed of the actors' noise streams (with each actor id) for requests that explore
