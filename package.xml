<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>radar_bias_ros</name>
  <version>0.1.0</version>
  <description>
    Online estimation of the azimuth biases of a surveillance radar network from the aircraft
    it tracks (D.A. Bedin's method), and the geometric accuracy map of that estimate.
  </description>
  <maintainer email="radar-bias@example.com">radar_bias_ros developers</maintainer>
  <license>Apache-2.0</license>

  <depend>rclpy</depend>
  <depend>radar_bias_msgs</depend>
  <depend>std_msgs</depend>
  <depend>diagnostic_msgs</depend>
  <depend>nav_msgs</depend>
  <depend>sensor_msgs</depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <build_depend>python3-numba</build_depend>  <!-- setup.py compiles the kernels ahead of time with it -->
  <exec_depend>python3-numba</exec_depend>  <!-- the JIT, for a build without the compiled kernels -->
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
