<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>servo_sim</name>
  <version>0.1.0</version>
  <description>
    Simulation of the position servomechanism of one industrial-robot joint (PM DC motor,
    gear with backlash, LuGre friction, saturation, dead zone) as separate rclpy nodes in
    lockstep, with P control, lead and adaptive friction compensation, MCAP/rosbag2
    recording, replay and step-metric reports.
  </description>
  <maintainer email="servo-sim@example.com">servo_sim maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- servo_benchmark's model-core baselines (servo_sim.core.reference: solve_ivp) -->
  <exec_depend>python3-scipy</exec_depend>
  <!-- python3-mcap is not a standard rosdep key: the mcap library is installed with pip
       from requirements.txt (scripts/bootstrap.sh does it); it brings zstandard and lz4,
       which servo_sim.bag imports for chunk compression. -->
  <exec_depend>python3-mcap</exec_depend>
  <!-- launch/servo.launch.py needs these on a full ROS 2 install -->
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>

  <!-- test/test_flake8.py runs flake8 (pinned in requirements.txt) -->
  <test_depend>ament_flake8</test_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
