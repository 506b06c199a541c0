# env_node parameters (defaults). ros2 run mav_explore env_node --ros-args --params-file config/env_node.yaml
env_node:
  ros__parameters:
    world: primitives        # a kind without seed draws a new world every episode
    seed: 0                  # seed of the first episode
    episodes: 0              # 0: run until stopped
    policy: random           # random, or server: every action from policy_server_node (get_action)
    mapper_namespace: ""     # namespace of the mapper_node to drive ("" = this node's)
    timeout: 10.0            # s to wait for the mapper's answers
    wait_for_mapper: false   # false: exit with code 1 when the mapper does not answer within timeout
    actor_id: 0              # this actor's id towards policy_server_node and trainer_node
    epsilon: 0.0             # chance of a random move instead of the policy server's (when actors is 0)
    actors: 0                # >0: epsilon from Ape-X's ladder for this many actors, replacing epsilon
    actor_index: 0           # this actor's place on the ladder, 0 (explores most) .. actors - 1
    noisy_exploration: false # true: the policy server's action under this actor's own noisy-layer noise (learning)
    send_transitions: false  # true: publish the episodes on transitions for trainer_node
    transition_batch: 32     # transitions per batch (an episode's end sends at once)
    max_batches_ahead: 4     # batches sent that trainer_node has not taken, beyond which it waits (-1: never)
