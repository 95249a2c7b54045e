<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>uav_prognosis</name>
  <version>0.1.0</version>
  <description>Li-Po state-of-charge estimation and flight-endurance / remaining-mission-time prognosis for multirotor UAVs.</description>
  <maintainer email="maintainers@uav-prognosis.org">uav_prognosis developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <!-- launch/uav_prognosis.launch.py -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- pip-only keys of rosdistro's rosdep/python.yaml (setup.py: install_requires, [logs]) -->
  <exec_depend>python3-filterpy-pip</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>
  <exec_depend>python3-pymavlink-pip</exec_depend>
  <exec_depend>mcap-ros2-support</exec_depend>
  <!-- pyulog (ULog reader, [logs] extra) has no rosdep key: pip install '.[logs]'; mcap comes with
       mcap-ros2-support -->
  <!-- uav-prognosis batch, its tables and HTML pages ([fleet] extra: dask[distributed], pyarrow, plotly):
       rosdistro's rosdep/python.yaml (and base.yaml) has no key for any of them, neither a python3-* nor
       a -pip one (checked at ros/rosdistro 8468e88c, 2026-08-22), so none is declared here: pip install
       '.[fleet]'. Without them batch stops with one error line and replay writes no HTML page. -->

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
