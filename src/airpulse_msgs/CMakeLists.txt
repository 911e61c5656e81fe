cmake_minimum_required(VERSION 3.16)
project(airpulse_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(std_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)

# The PyPI ROS 2 wheels export the include directories of the machine they were
# built on (/opt/python/cp311-cp311/...). CMake refuses imported targets whose
# INTERFACE_INCLUDE_DIRECTORIES do not exist, so drop absolute include dirs that
# are missing here. On a normal ROS 2 installation every path exists and this
# loop changes nothing.
function(airpulse_drop_missing_include_dirs)
  get_property(_targets DIRECTORY PROPERTY IMPORTED_TARGETS)
  foreach(_t ${_targets})
    get_target_property(_inc ${_t} INTERFACE_INCLUDE_DIRECTORIES)
    if(_inc)
      set(_kept "")
      foreach(_d ${_inc})
        if(IS_ABSOLUTE "${_d}" AND NOT EXISTS "${_d}" AND NOT "${_d}" MATCHES "^\\$<")
          message(STATUS "airpulse_msgs: dropping missing include dir ${_d} of ${_t}")
        else()
          list(APPEND _kept "${_d}")
        endif()
      endforeach()
      set_target_properties(${_t} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_kept}")
    endif()
  endforeach()
endfunction()
airpulse_drop_missing_include_dirs()

set(msg_files
  "msg/Modulation.msg"
  "msg/CpgState.msg"
  "msg/ServoCommand.msg"
  "msg/AttitudeEstimate.msg"
  "msg/AttitudeSetpoint.msg"
  "msg/ControllerStatus.msg"
  "msg/LinkStatus.msg"
  "msg/PowerStatus.msg"
  "msg/RcStatus.msg"
  "msg/SimGroundTruth.msg"
  "msg/ArmRequest.msg"
  "msg/ArmReply.msg"
)

rosidl_generate_interfaces(${PROJECT_NAME}
  ${msg_files}
  DEPENDENCIES builtin_interfaces std_msgs geometry_msgs
)

# Shared rclpy plumbing of the AirPulse nodes (parameter ranges, QoS, main()).
find_package(ament_cmake_python REQUIRED)
ament_python_install_package(airpulse_ros)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
