<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>mpm_ros</name>
  <version>0.1.0</version>
  <description>
    Posture suggestions for legged and humanoid robots: many diverse low-static-torque postures
    near an operator's nominal posture, found with maximize-perturb-minimize (Max-sigma-Min) under
    a time budget.
  </description>
  <maintainer email="mpm_ros@example.com">mpm_ros developers</maintainer>
  <license>Apache-2.0</license>

  <!-- Every key below resolves with rosdep on Jazzy. What has no key comes from pip:
       threadpoolctl, osqp, daqp and viser (README, "In a ROS 2 workspace");
       test/test_workspace.py checks that every module the package imports is named here or
       there. -->

  <!-- The client library and the interfaces whose messages the nodes use. -->
  <depend>rclpy</depend>
  <depend>rcl_interfaces</depend>
  <depend>builtin_interfaces</depend>
  <depend>geometry_msgs</depend>
  <depend>sensor_msgs</depend>
  <depend>std_msgs</depend>
  <depend>std_srvs</depend>
  <depend>trajectory_msgs</depend>
  <depend>visualization_msgs</depend>

  <!-- The compiled kernel (mpm_ros/core/native) builds against pinocchio's, coal's and
       Eigen's headers and links against their libraries. -->
  <depend>pinocchio</depend>
  <depend>coal</depend>
  <build_depend>eigen</build_depend>

  <!-- Python libraries, needed at run time only. -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <!-- The pictures (mpm-suggest/mpm-demo png output) and the operator page's URDF. -->
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-yourdfpy-pip</exec_depend>
  <!-- mpm-demo and mpm-soak run their node on a private ROS domain. -->
  <exec_depend>domain_coordinator</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <test_depend>python3-mypy</test_depend>
  <test_depend>python3-ruff-pip</test_depend>
  <test_depend>python3-colcon-common-extensions</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
