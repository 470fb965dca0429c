cmake_minimum_required(VERSION 3.8)
project(qeelgs_interfaces)

if(CMAKE_COMPILER_IS_GNUCXX OR CMAKE_CXX_COMPILER_ID MATCHES "Clang")
  add_compile_options(-Wall -Wextra -Wpedantic)
endif()

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(action_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/ControlTrajectory.msg"
  "msg/StateEstimate.msg"
  "srv/ComputeMinEnergy.srv"
  "srv/ComputeSnr.srv"
  "srv/ComputeProbability.srv"
  "srv/PlanTrajectory.srv"
  "srv/ComputeTradeoff.srv"
  "action/ExecutePlan.action"
  "action/Validate.action"
  DEPENDENCIES std_msgs builtin_interfaces action_msgs
)

ament_export_dependencies(rosidl_default_runtime)

ament_package()
