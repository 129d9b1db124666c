"""
Bring up the uncal_localizer localizer (and optionally the fiducial detector).

    ros2 launch uncal_localizer localizer.launch.py params_file:=my_map.yaml
    ros2 launch uncal_localizer localizer.launch.py params_file:=my_map.yaml \
        nav_params_file:=my_frames.yaml use_sim_time:=true autostart:=false detector:=true

params_file holds the landmark map (and any parameter, keyed /** or localizer:);
nav_params_file the frames and TF settings (default: config/nav2_localizer.yaml). With
autostart:=false the node waits for nav2's lifecycle manager (README: "With nav2").
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue


def generate_launch_description() -> LaunchDescription:
    """Return the launch description: arguments, localizer, optional detector."""
    share = get_package_share_directory('uncal_localizer')
    config = os.path.join(share, 'config')
    arguments = [
        ('params_file', os.path.join(config, 'landmarks.yaml'),
         'Parameters file with the landmark map (keyed /** or localizer:).'),
        ('nav_params_file', os.path.join(config, 'nav2_localizer.yaml'),
         'Parameters file with frames, TF and QoS settings, applied after params_file.'),
        ('namespace', '', 'Namespace of the nodes (and of their relative topics).'),
        ('use_sim_time', 'false', 'Use /clock (a bag player, a simulator).'),
        ('autostart', 'true', 'Configure and activate at start; false: wait for a '
         'lifecycle manager.'),
        ('log_level', 'info', 'Logging level of the nodes.'),
        ('detector', 'false', 'Also start the fiducial detector (image -> detections).'),
        ('detector_params_file', os.path.join(config, 'nav2_localizer.yaml'),
         'Parameters file of the detector (keyed /** or detector:).'),
    ]
    sim_time = ParameterValue(LaunchConfiguration('use_sim_time'), value_type=bool)
    autostart = ParameterValue(LaunchConfiguration('autostart'), value_type=bool)
    log = ['--ros-args', '--log-level', LaunchConfiguration('log_level')]
    localizer = Node(
        package='uncal_localizer', executable='localizer', name='localizer',
        namespace=LaunchConfiguration('namespace'), output='screen', emulate_tty=True,
        parameters=[LaunchConfiguration('params_file'), LaunchConfiguration('nav_params_file'),
                    {'use_sim_time': sim_time, 'autostart': autostart}],
        arguments=log)
    detector = Node(
        package='uncal_localizer', executable='detector', name='detector',
        namespace=LaunchConfiguration('namespace'), output='screen', emulate_tty=True,
        parameters=[LaunchConfiguration('detector_params_file'),
                    {'use_sim_time': sim_time}],
        arguments=log, condition=IfCondition(LaunchConfiguration('detector')))
    return LaunchDescription(
        [DeclareLaunchArgument(name, default_value=default, description=text)
         for name, default, text in arguments] + [localizer, detector])
