cmake_minimum_required(VERSION 3.16)
project(mav_explore_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)
find_package(action_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/LocalMap.msg"
  "msg/ActionCommand.msg"
  "msg/StepResult.msg"
  "msg/TransitionBatch.msg"
  "msg/PolicyWeights.msg"
  "msg/TrainerProgress.msg"
  "msg/PlannedSegment.msg"
  "srv/ResetEpisode.srv"
  "srv/GetAction.srv"
  "action/Explore.action"
  DEPENDENCIES std_msgs geometry_msgs action_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
