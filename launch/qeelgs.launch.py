"""
Start the qeelgs node, plain or as a lifecycle node.

    ros2 launch qeelgs_ros qeelgs.launch.py params_file:=config/planar_base.yaml
    ros2 launch launch/qeelgs.launch.py namespace:=/robot1 lifecycle:=true autostart:=true
    ros2 launch qeelgs_ros qeelgs.launch.py command_topic:=/effort_controller/commands

Arguments: ``params_file``, ``namespace``, ``node_name``, ``use_sim_time``,
``log_level``, ``command_topic`` (remap of ``~/control_command``),
``joint_trajectory_topic`` (remap of ``~/joint_trajectory``), ``lifecycle``
(``qeelgs_lifecycle_node``) and ``autostart`` (configure, then activate, a
lifecycle node).  The parameter file's section for the default
name (``qeelgs:``) is handed to the node under any name and namespace
(:func:`qeelgs_ros.node.launch_params.node_parameter_file`).
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, OpaqueFunction
from launch.actions import RegisterEventHandler, SetEnvironmentVariable
from launch.events import matches_action
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import LifecycleNode, Node
from launch_ros.event_handlers import OnStateTransition
from launch_ros.events.lifecycle import ChangeState
from lifecycle_msgs.msg import Transition
from qeelgs_ros.node.launch_params import node_parameter_file

#: Launch arguments: name -> (default, description).
ARGUMENTS = {
    'params_file': (os.path.join(get_package_share_directory('qeelgs_ros'), 'config',
                                 'drone_altitude.yaml'),
                    'YAML file of the node parameters (section qeelgs, /** or /ns/qeelgs)'),
    'namespace': ('', 'Namespace of the node (e.g. /robot1)'),
    'node_name': ('qeelgs', 'Name of the node'),
    'use_sim_time': ('false', 'Use the /clock topic (simulated time)'),
    'log_level': ('info', 'Logging level of the node (debug, info, warn, error)'),
    'command_topic': ('~/control_command',
                      'Topic of the streamed commands (remap of ~/control_command)'),
    'joint_trajectory_topic': ('~/joint_trajectory',
                               'Topic of the plans as JointTrajectory, with joints set '
                               '(remap of ~/joint_trajectory)'),
    'lifecycle': ('false', 'Start qeelgs_lifecycle_node (managed) instead of qeelgs_node'),
    'autostart': ('true', 'With lifecycle:=true: configure, then activate, at start'),
}


def _true(value):
    return value.strip().lower() in ('true', '1', 'yes', 'on')


def _node_actions(context):
    value = {name: LaunchConfiguration(name).perform(context) for name in ARGUMENTS}
    lifecycle = _true(value['lifecycle'])
    options = {
        'package': 'qeelgs_ros',
        'executable': 'qeelgs_lifecycle_node' if lifecycle else 'qeelgs_node',
        'name': value['node_name'], 'namespace': value['namespace'], 'output': 'screen',
        'parameters': [node_parameter_file(value['params_file'], value['node_name']),
                       {'use_sim_time': _true(value['use_sim_time'])}],
        'remappings': [('~/control_command', value['command_topic']),
                       ('~/joint_trajectory', value['joint_trajectory_topic'])],
        'ros_arguments': ['--log-level', value['log_level']],
    }
    if not lifecycle:
        return [Node(**options)]
    node = LifecycleNode(**options)
    if not _true(value['autostart']):
        return [node]

    def change(transition):
        return EmitEvent(event=ChangeState(lifecycle_node_matcher=matches_action(node),
                                           transition_id=transition))
    activate = RegisterEventHandler(OnStateTransition(
        target_lifecycle_node=node, start_state='configuring', goal_state='inactive',
        entities=[change(Transition.TRANSITION_ACTIVATE)]))
    return [node, activate, change(Transition.TRANSITION_CONFIGURE)]


def generate_launch_description():
    """Return the launch description of one qeelgs node."""
    return LaunchDescription([
        # Keep DDS discovery on the loopback interface.
        SetEnvironmentVariable('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST'),
        *[DeclareLaunchArgument(name, default_value=default, description=description)
          for name, (default, description) in ARGUMENTS.items()],
        OpaqueFunction(function=_node_actions),
    ])
