<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>rmpc_controller</name>
  <version>0.1.0</version>
  <description>
    Robust MPC for a differential-drive base in chained form, solved by a
    primal-dual neural network, with a simulator, a CANopen drive interface
    and ROS 2 nodes.
  </description>
  <maintainer email="maintainer@example.com">rmpc_controller maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>tf2_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-can</exec_depend>
  <!-- ros2 launch rmpc_controller rmpc.launch.py -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <!-- osqp, canopen, rosbags and numba (llvmlite) come from PyPI into a venv made with
       (system site packages) on top of apt's ROS 2: requirements-robot.txt (README, "Running on
       a robot"). Their rosdep keys are pip keys (canopen-pip, python3-rosbags-pip; none for
       osqp), which rosdep would install with the system pip, refused on Ubuntu 24.04 (PEP 668);
       python3-numba (apt) is not used, the PDNN kernel is tested with requirements-robot.txt's. -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
