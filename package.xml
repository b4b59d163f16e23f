<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>quad_stability</name>
  <version>0.1.0</version>
  <description>Quadruped walk and trot with CoM dynamic planning and GRF optimisation (Han et al. 2023), with a pybullet simulator, MCAP bags and experiments.</description>
  <maintainer email="dev@quad-stability.invalid">quad_stability developers</maintainer>
  <license>BSD-3-Clause</license>

  <!-- Every key below resolves with rosdep on Jazzy (ROS packages, or rosdistro's
       rosdep/base.yaml and python.yaml; the -pip keys install from PyPI). What rosdep
       cannot resolve is in docs/running.md ("A full ROS 2 install"): mcap (run), osqp (tests). -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>quad_stability_msgs</exec_depend>
  <exec_depend>tf2_msgs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>rosidl_runtime_py</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>ros2launch</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-pil</exec_depend>
  <exec_depend>pinocchio</exec_depend>
  <exec_depend>proxsuite</exec_depend>
  <exec_depend>python3-pybullet-pip</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <!-- the nodes decode their 500 Hz inputs with rosbags' CDR deserializer (nodes/common.py) -->
  <exec_depend>python3-rosbags-pip</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <test_depend>quadprog-pip</test_depend>
  <test_depend>mcap-ros2-support</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
