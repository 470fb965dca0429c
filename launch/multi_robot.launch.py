"""
Start three namespaced qeelgs nodes, each on its own parameter file (a fleet on one graph).

    ros2 launch qeelgs_ros multi_robot.launch.py robot2_params:=/path/to/other.yaml

``/robot1/qeelgs`` runs the drone altitude model, ``/robot2/qeelgs`` the planar
base, ``/robot3/qeelgs`` the manipulator joint; each node is started as
``qeelgs_node --ros-args -r __ns:=/robotN --params-file FILE``, FILE holding the
section of its parameter file
(:func:`qeelgs_ros.node.launch_params.node_parameter_file`).
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction, SetEnvironmentVariable
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from qeelgs_ros.node.launch_params import node_parameter_file

#: Namespace and default parameter file of each robot.
ROBOTS = {
    'robot1': 'drone_altitude.yaml',
    'robot2': 'planar_base.yaml',
    'robot3': 'manipulator_joint_r.yaml',
}


def _node_actions(context):
    return [Node(package='qeelgs_ros', executable='qeelgs_node', name='qeelgs',
                 namespace=f'/{robot}', output='screen',
                 parameters=[node_parameter_file(
                     LaunchConfiguration(f'{robot}_params').perform(context))])
            for robot in ROBOTS]


def generate_launch_description():
    """Return the launch description of the three nodes."""
    config = os.path.join(get_package_share_directory('qeelgs_ros'), 'config')
    return LaunchDescription([
        # Keep DDS discovery on the loopback interface.
        SetEnvironmentVariable('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST'),
        *[DeclareLaunchArgument(f'{robot}_params', default_value=os.path.join(config, name),
                                description=f'Parameter file of /{robot}/qeelgs')
          for robot, name in ROBOTS.items()],
        OpaqueFunction(function=_node_actions),
    ])
