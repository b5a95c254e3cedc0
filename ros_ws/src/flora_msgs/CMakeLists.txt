cmake_minimum_required(VERSION 3.8)
project(flora_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/RoiArray.msg"
  "msg/FlowState.msg"
  "msg/PotentialState.msg"
  "msg/RewardState.msg"
  "msg/EpisodeEvent.msg"
  "msg/Action.msg"
  "msg/SimGroundTruth.msg"
  "msg/SuccessSignal.msg"
  "srv/ResetEpisode.srv"
  DEPENDENCIES std_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
