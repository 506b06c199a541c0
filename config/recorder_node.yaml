# recorder_node parameters (defaults). ros2 run mav_explore recorder_node --ros-args --params-file config/recorder_node.yaml
recorder_node:
  ros__parameters:
    output: ""               # bag folder; "" = bags/mav_explore_<date-time>
    # topics: [/step_result, /map]   # leave unset to record every topic
    max_bag_size: 0          # bytes per file before a split (0: never)
    max_bag_duration: 0.0    # s per file before a split (0: never)
    chunk_size: 1048576      # bytes; a crash loses at most one chunk
    compression: lz4         # lz4 | zstd | none
    discovery_period: 0.5    # s between looks for new topics
    wait_for_topics: false   # with topics: take nothing until every one of them has a publisher
