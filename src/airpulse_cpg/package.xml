<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>airpulse_cpg</name>
  <version>0.1.0</version>
  <description>STAR phase-domain rhythm generator (CPG) and wing servo calibration.</description>
  <maintainer email="dev@airpulse.invalid">AirPulse developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>airpulse_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>

  <exec_depend>python3-rich</exec_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
