"""Start the qeelgs node with a parameter file (for full ROS 2 installations)."""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, SetEnvironmentVariable
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description():
    """Return the launch description of the qeelgs node."""
    default_params = os.path.join(
        get_package_share_directory('qeelgs_ros'), 'config', 'drone_altitude.yaml')
    params_file = LaunchConfiguration('params_file')
    return LaunchDescription([
        # Keep DDS discovery on the loopback interface.
        SetEnvironmentVariable('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST'),
        DeclareLaunchArgument(
            'params_file',
            default_value=default_params,
            description='YAML file with the parameters of the qeelgs node'),
        Node(
            package='qeelgs_ros',
            executable='qeelgs_node',
            name='qeelgs',
            output='screen',
            parameters=[params_file],
        ),
    ])
