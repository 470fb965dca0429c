"""
Start three namespaced qeelgs nodes, each on its own parameter file (a fleet on one graph).

    ros2 launch qeelgs_ros multi_robot.launch.py robot2_params:=/path/to/other.yaml
    ros2 launch qeelgs_ros multi_robot.launch.py robot1_command_topic:=/robot1/arm/commands

``/robot1/qeelgs`` runs the drone altitude model, ``/robot2/qeelgs`` the planar
base, ``/robot3/qeelgs`` the manipulator joint; each node is started as
``qeelgs_node --ros-args -r __ns:=/robotN --params-file FILE``, FILE holding the
section of its parameter file
(:func:`qeelgs_ros.node.launch_params.node_parameter_file`).  Per robot,
``robotN_command_topic`` and ``robotN_joint_trajectory_topic`` remap
``~/control_command`` and ``~/joint_trajectory`` (as ``command_topic`` and
``joint_trajectory_topic`` of ``qeelgs.launch.py``).
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction, SetEnvironmentVariable
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from qeelgs_ros.node.launch_params import node_parameter_file

#: Remapped topics: launch argument suffix -> (topic of the node, description).
REMAPS = {
    'command_topic': ('~/control_command', 'Topic of the streamed commands'),
    'joint_trajectory_topic': ('~/joint_trajectory', 'Topic of the plans as JointTrajectory'),
}
#: Namespace and default parameter file of each robot.
ROBOTS = {
    'robot1': 'drone_altitude.yaml',
    'robot2': 'planar_base.yaml',
    'robot3': 'manipulator_joint_r.yaml',
}


def _node_actions(context):
    def value(name):
        return LaunchConfiguration(name).perform(context)
    return [Node(package='qeelgs_ros', executable='qeelgs_node', name='qeelgs',
                 namespace=f'/{robot}', output='screen',
                 parameters=[node_parameter_file(value(f'{robot}_params'))],
                 remappings=[(topic, value(f'{robot}_{suffix}'))
                             for suffix, (topic, _) in REMAPS.items()])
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
        *[DeclareLaunchArgument(f'{robot}_{suffix}', default_value=topic,
                                description=f'{text} of /{robot}/qeelgs (remap of {topic})')
          for robot in ROBOTS for suffix, (topic, text) in REMAPS.items()],
        OpaqueFunction(function=_node_actions),
    ])
