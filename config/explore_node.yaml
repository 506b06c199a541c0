# explore_node parameters (defaults). ros2 run mav_explore explore_node --ros-args --params-file config/explore_node.yaml
explore_node:
  ros__parameters:
    mapper_namespace: ""          # the mapper_node to explore with ("" = this node's namespace)
    mode: sim                     # the mapper's mode: sim (a mission resets it) or live (a robot flies its goals)
    settle_scans: 5               # live: answers without progress after which a move counts as refused
    agent: dqn                    # local agent: dqn (policy_server_node's get_action), frontier, random
    policy_namespace: ""          # where policy_server_node serves get_action (agent dqn)
    global_planner: frontier      # none, best-position, frontier (a goal may name another)
    max_steps: 3000               # step budget of a mission whose goal gives none
    stuck_steps: 3                # steps without discoveries before the global planner takes over
    stuck_collisions: 3           # collisions in a row before the global planner takes over
    check_every: 25               # steps between frontier checks when there is no global planner
    seed: 0                       # seed of the random agent
    no_revisit_steps: 30          # agent dqn: mask the moves back to the last poses, as the served model was trained
    start_on_launch: false        # true: run one mission at start, then exit (the demo)
    timeout: 10.0                 # seconds to wait for the mapper's or the policy server's answers
