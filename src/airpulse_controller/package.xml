<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>airpulse_controller</name>
  <version>0.1.0</version>
  <description>PID pitch and yaw loops on the measured control channels, allocation, references, arming and failsafe.</description>
  <maintainer email="dev@airpulse.invalid">AirPulse developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>airpulse_msgs</exec_depend>
  <exec_depend>airpulse_estimator</exec_depend>

  <exec_depend>rcl_interfaces</exec_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
