"""
Bring up the uncal_localizer structure node (landmark map from known camera poses).

    ros2 launch uncal_localizer structure.launch.py params_file:=my_structure.yaml

params_file: the structure node's parameters (keyed /** or structure:; default
config/structure.yaml). SIGINT saves the map and the state before exiting.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue


def generate_launch_description() -> LaunchDescription:
    """Return the launch description: arguments and the structure node."""
    config = os.path.join(get_package_share_directory('uncal_localizer'), 'config')
    arguments = [
        ('params_file', os.path.join(config, 'structure.yaml'),
         'Parameters file of the structure node (keyed /** or structure:).'),
        ('namespace', '', 'Namespace of the node (and of its relative topics).'),
        ('use_sim_time', 'false', 'Use /clock (a bag player, a simulator).'),
        ('autostart', 'true', 'Configure and activate at start; false: wait for a '
         'lifecycle manager.'),
        ('log_level', 'info', 'Logging level of the node.'),
    ]
    structure = Node(
        package='uncal_localizer', executable='structure', name='structure',
        namespace=LaunchConfiguration('namespace'), output='screen', emulate_tty=True,
        parameters=[LaunchConfiguration('params_file'), {
            'use_sim_time': ParameterValue(LaunchConfiguration('use_sim_time'),
                                           value_type=bool),
            'autostart': ParameterValue(LaunchConfiguration('autostart'), value_type=bool)}],
        arguments=['--ros-args', '--log-level', LaunchConfiguration('log_level')])
    return LaunchDescription(
        [DeclareLaunchArgument(name, default_value=default, description=text)
         for name, default, text in arguments] + [structure])
