# sim_robot_node parameters (defaults). ros2 run mav_explore sim_robot_node --ros-args --params-file config/sim_robot_node.yaml
sim_robot_node:
  ros__parameters:
    world: rooms:seed=1           # the world the robot flies in (a world spec, as mapper_node takes them)
    seed: 0                       # seed of the start place
    speed: 2.0                    # flying speed in m/s
    scan_period: 0.05             # seconds between scans (and odometry)
    max_range: 6.0                # laser range in metres
