# viewer_node parameters (defaults). ros2 run mav_explore viewer_node --ros-args --params-file config/viewer_node.yaml
# Then open ws://127.0.0.1:8765 in the Foxglove app and import config/foxglove_layout.json.
viewer_node:
  ros__parameters:
    host: 127.0.0.1          # 0.0.0.0 serves every interface: only on a network you trust
    port: 8765               # 0: any free port (logged)
    # topics: [/map, /step_result, /exploration_path]   # leave unset to serve every topic
    discovery_period: 0.5    # s between looks at the graph and the clients
