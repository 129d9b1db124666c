<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>uncal_localizer</name>
  <version>0.1.0</version>
  <description>
    Camera localization from known landmarks without camera calibration: pose from
    image measurements invariant to the camera internals (Werman, Banerjee, Dutta Roy, Qiu),
    with self-calibration as a by-product and structure from known motion.
  </description>
  <maintainer email="maintainers@uncal-localizer.invalid">uncal_localizer maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- Python-only dependencies installed from PyPI (no rosdep keys needed on a robot):
       rosbags and mcap, for bag replay and the simulator; see README.md. -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>tf2_msgs</exec_depend>
  <!-- Optional detection inputs (input_type apriltag / detection2d). -->
  <exec_depend>apriltag_msgs</exec_depend>
  <exec_depend>vision_msgs</exec_depend>
  <!-- launch/*.launch.py -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-yaml</exec_depend>

  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
