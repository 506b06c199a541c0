# mapper_node parameters (defaults). Run with: ros2 run mav_explore mapper_node --ros-args --params-file config/mapper_node.yaml
mapper_node:
  ros__parameters:
    mode: sim                    # sim: simulated world and sensor; live: integrate scan at odom poses
    world: "primitives:seed=0"   # primitives:seed=N | rooms:seed=N | map:PATH.yaml
    seed: 0                      # seed of the first episode; later resets count up
    map_period: 1.0              # s between publications of the whole map (nav_msgs/OccupancyGrid)
    resolution: 0.2              # m per voxel
    submap_size: 128             # cells per side of the local submap
    esdf_max_distance: 2.0       # m, ESDF truncation
    robot_radius: 0.3            # m
    collision_margin: 0.05       # m of clearance beyond the radius below which a move is a collision
    step_size: 0.5               # m, an action's default magnitude
    max_step_size: 2.0           # m, the longest move an action may ask for
    fov_deg: 100.0               # depth camera field of view; 360 = lidar
    rays: 352
    max_range: 6.0               # m
    range_noise_std: 0.05        # m
    dropout_prob: 0.02
    spurious_prob: 0.01
    log_odds_hit: 0.85
    log_odds_miss: -0.4
    log_odds_clamp: 3.5
    live_width: 100.0            # live mode: map extent and corner
    live_height: 100.0
    live_origin_x: -50.0
    live_origin_y: -50.0
    live_max_jump: 1.0           # live mode: odometry jumps longer than this (m) are not swept (a relocalisation)
