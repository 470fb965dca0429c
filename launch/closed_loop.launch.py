"""Start the qeelgs node and the simulated plant on one parameter file (full ROS 2 installs)."""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, SetEnvironmentVariable
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue


def generate_launch_description():
    """Return the launch description of qeelgs_node and qeelgs_plant."""
    default_params = os.path.join(
        get_package_share_directory('qeelgs_ros'), 'config', 'drone_altitude.yaml')
    params_file = LaunchConfiguration('params_file')
    namespace = LaunchConfiguration('namespace')
    seed = ParameterValue(LaunchConfiguration('seed'), value_type=int)
    return LaunchDescription([
        # Keep DDS discovery on the loopback interface.
        SetEnvironmentVariable('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST'),
        DeclareLaunchArgument(
            'params_file', default_value=default_params,
            description='YAML file with the parameters of the qeelgs node (and of the plant)'),
        DeclareLaunchArgument(
            'namespace', default_value='',
            description='Namespace of both nodes (the plant uses the relative qeelgs/ topics)'),
        DeclareLaunchArgument(
            'seed', default_value='0', description='Seed of the plant (plant.seed)'),
        Node(
            package='qeelgs_ros',
            executable='qeelgs_node',
            name='qeelgs',
            namespace=namespace,
            output='screen',
            parameters=[params_file],
        ),
        Node(
            package='qeelgs_ros',
            executable='qeelgs_plant',
            name='qeelgs_plant',
            namespace=namespace,
            output='screen',
            parameters=[params_file, {'plant.seed': seed}],
        ),
    ])
