<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>tdrive</name>
  <version>0.1.0</version>
  <description>Friction-regime detection and radial-preload control for the variable-diameter internal
    drive of a telescopic tube mast: the contact and friction model, a simulated plant, and ROS 2 nodes.</description>
  <maintainer email="tdrive@example.com">tdrive developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- the bag library: rosdep's key installs it from pip unpinned; the recorder needs the version
       pinned in requirements.txt (README, "On a ROS 2 Jazzy install") -->
  <exec_depend>python3-rosbags-pip</exec_depend>
  <!-- tdrive sweep: rosdep has a key for pandas only; dask, distributed and pyarrow come from pip (README) -->
  <exec_depend>python3-pandas</exec_depend>

  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
