cmake_minimum_required(VERSION 3.16)
project(radar_bias_msgs)

# The PyPI ROS wheels do not pull every piece ament_cmake needs: name them explicitly.
find_package(ament_cmake_core REQUIRED)
find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/RadarPlot.msg"
  "msg/RadarPlotArray.msg"
  "msg/BiasEstimate.msg"
  "msg/ReferencePlot.msg"
  "msg/ReferencePlotArray.msg"
  "srv/GetGeometricAccuracy.srv"
  DEPENDENCIES std_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
