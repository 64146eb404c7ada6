<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>pvq_nodes</name>
  <version>0.1.0</version>
  <description>Nodes of the pvq SCADA emulation (PV inverter plants, load meters, feeder solver, OPF dispatcher, clock, recorder) and their ROS-free numerical core (feeder data, AC power flow, casadi/IPOPT OPF, PV and inverter models).</description>
  <maintainer email="pvq-maintainers@users.noreply.github.com">pvq maintainers</maintainer>
  <license>Apache-2.0</license>

  <depend>pvq_msgs</depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- pip-only rosdep keys (ros/rosdistro rosdep/python.yaml) -->
  <exec_depend>casadi-pip</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>
  <!-- pvlib, pandapower, simbench and pyarrow have no rosdep key: requirements.txt pins them (setup.sh), as it
       does foxglove-sdk, aiohttp and plotly (the live views), for which no rosdep key was verified -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
