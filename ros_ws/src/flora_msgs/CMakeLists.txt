cmake_minimum_required(VERSION 3.8)
project(flora_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(sensor_msgs REQUIRED)
find_package(builtin_interfaces REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/RoiArray.msg"
  "msg/FlowState.msg"
  "msg/PotentialState.msg"
  "msg/RewardState.msg"
  "msg/EpisodeEvent.msg"
  "msg/Action.msg"
  "msg/SimGroundTruth.msg"
  "msg/SuccessSignal.msg"
  "msg/RgbdFrame.msg"
  "srv/ResetEpisode.srv"
  DEPENDENCIES std_msgs sensor_msgs builtin_interfaces
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
