# replay_node parameters (defaults). ros2 run mav_explore replay_node --ros-args --params-file config/replay_node.yaml -p bag:=bags/run1
replay_node:
  ros__parameters:
    rate: 1.0
    loop: false
    # topics: [/map]         # leave unset to play every topic
    start_offset: 0.0        # s into the bag
    wait_for_subscribers: false
    # commands: [/uav1/cmd]  # more command topics (ActionCommand topics always are)
    play_commands: false     # command topics are played only when named in topics or with this
