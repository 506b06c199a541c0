# env_node parameters (defaults). ros2 run mav_explore env_node --ros-args --params-file config/env_node.yaml
env_node:
  ros__parameters:
    world: primitives        # a kind without seed draws a new world every 10,000 steps
    seed: 0                  # seed of the first episode
    episodes: 0              # 0: run until stopped
    policy: random
    mapper_namespace: ""     # namespace of the mapper_node to drive ("" = this node's)
    timeout: 10.0            # s to wait for the mapper's answers
    wait_for_mapper: false   # false: exit with code 1 when the mapper does not answer within timeout
