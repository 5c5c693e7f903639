<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>bladevib_ros</name>
  <version>0.1.0</version>
  <description>Target-free vision-based vibration measurement of wind-turbine blades from a hovering UAV:
    undistortion, DSST multi-point tracking, drift compensation with MAVLink telemetry and
    sliding-window modal identification, live and on recorded bags.</description>
  <maintainer email="dev@bladevib.invalid">bladevib_ros developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <!-- Not in rosdep's base keys on every platform: installed with pip on the
       companion computer (see README, "Live on a drone"). -->
  <exec_depend>python3-pymavlink</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>
  <!-- Only for `bladevib amplify` (PyAV) and `bladevib fleet` (Dask distributed, SQLAlchemy + psycopg
       for a catalogue on a database server); pip. -->
  <exec_depend>python3-av</exec_depend>
  <exec_depend>python3-distributed</exec_depend>
  <exec_depend>python3-sqlalchemy</exec_depend>
  <exec_depend>python3-psycopg</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
