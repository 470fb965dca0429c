<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>qeelgs_ros</name>
  <version>0.1.0</version>
  <description>ROS 2 node and command-line tools of qeelgs.</description>

  <maintainer email="dev@qeelgs.example">qeelgs developers</maintainer>

  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>action_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>qeelgs_interfaces</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <!-- launch/qeelgs.launch.py -->
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <!-- threadpoolctl has no rosdep key: it is optional (without it BLAS keeps its own
       thread count); `pip install threadpoolctl` to pin BLAS to one thread. -->

  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <!-- The 50-digit reference tests also need mpmath, which has no rosdep key:
       `pip install mpmath` (requirements.txt pins it). -->

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
