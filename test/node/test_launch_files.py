"""
The launch files (``launch`` is not installable here): what they declare and what they start.

``launch/qeelgs.launch.py`` and ``launch/multi_robot.launch.py`` are read as
Python syntax trees: they must parse, define ``generate_launch_description``
and declare the documented arguments, and the executables they name must be
console scripts of ``setup.py``.  The fleet test then starts the three nodes
exactly as ``multi_robot.launch.py`` does (its ``ROBOTS`` table:
``qeelgs_node --ros-args -r __ns:=/robotN --params-file FILE`` with FILE from
:func:`qeelgs_ros.node.launch_params.node_parameter_file`) and checks that each
answers with its own model.
"""

import ast
import os

import pytest
from qeelgs_ros.engine import Solver
from qeelgs_ros.node.launch_params import node_parameter_file
from qeelgs_ros.params import load_model, load_parameter_file
from support.paths import CONFIG, ROOT

LAUNCH = os.path.join(ROOT, 'launch')
SINGLE = os.path.join(LAUNCH, 'qeelgs.launch.py')
FLEET = os.path.join(LAUNCH, 'multi_robot.launch.py')
SINGLE_ARGUMENTS = {'params_file', 'namespace', 'node_name', 'use_sim_time', 'log_level',
                    'command_topic', 'joint_trajectory_topic', 'lifecycle', 'autostart'}
#: The node's topics a launch argument remaps, and their default (no remap).
REMAPPED = {'command_topic': '~/control_command', 'joint_trajectory_topic': '~/joint_trajectory'}


def tree_of(path):
    with open(path, encoding='utf-8') as stream:
        return ast.parse(stream.read(), filename=path)


def literal_table(tree, name):
    """Return the value of the module-level literal assignment ``name = {...}``."""
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(
                isinstance(target, ast.Name) and target.id == name for target in node.targets):
            if isinstance(node.value, ast.Dict):
                return {ast.literal_eval(key): node.value.values[index]
                        for index, key in enumerate(node.value.keys)}
    raise AssertionError(f'{name} is not defined as a dict literal')


def strings(tree):
    return {node.value for node in ast.walk(tree)
            if isinstance(node, ast.Constant) and isinstance(node.value, str)}


def calls(tree, name):
    return [node for node in ast.walk(tree) if isinstance(node, ast.Call) and (
        getattr(node.func, 'id', None) == name or getattr(node.func, 'attr', None) == name)]


def console_scripts():
    setup = tree_of(os.path.join(ROOT, 'setup.py'))
    scripts = set()
    for text in strings(setup):
        if ' = qeelgs_ros.' in text:
            scripts.add(text.split(' = ')[0].strip())
    return scripts


@pytest.mark.parametrize('path', [SINGLE, FLEET], ids=['qeelgs', 'multi_robot'])
def test_launch_file_parses_and_describes_a_launch(path):
    tree = tree_of(path)
    functions = {node.name for node in tree.body if isinstance(node, ast.FunctionDef)}
    assert 'generate_launch_description' in functions
    assert calls(tree, 'DeclareLaunchArgument') and calls(tree, 'LaunchDescription')
    # Discovery stays on loopback, as everywhere in the package.
    assert {'ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST'} <= strings(tree)
    named = {text for text in strings(tree) if text.startswith('qeelgs_') and '_node' in text}
    assert named and named <= console_scripts()


def test_single_node_launch_declares_its_arguments():
    tree = tree_of(SINGLE)
    table = literal_table(tree, 'ARGUMENTS')
    assert set(table) == SINGLE_ARGUMENTS
    # Each is declared (one DeclareLaunchArgument over the table) and read at launch time.
    declared = calls(tree, 'DeclareLaunchArgument')
    assert any(isinstance(arg, ast.Name) and arg.id == 'name' for call in declared
               for arg in call.args)
    defaults = {name: ast.literal_eval(value.elts[0]) for name, value in table.items()
                if isinstance(value.elts[0], ast.Constant)}
    assert defaults['node_name'] == 'qeelgs' and defaults['lifecycle'] == 'false'
    for argument, topic in REMAPPED.items():
        assert defaults[argument] == topic
    assert {'qeelgs_lifecycle_node', 'qeelgs_node', '--log-level'} <= strings(tree)
    assert remapped_topics(tree) == {topic: argument for argument, topic in REMAPPED.items()}


def remapped_topics(tree):
    """Return ``{topic: argument}`` of the ``(topic, value['argument'])`` remapping pairs."""
    pairs = {}
    for node in ast.walk(tree):
        if (isinstance(node, ast.Tuple) and len(node.elts) == 2
                and isinstance(node.elts[0], ast.Constant) and str(node.elts[0].value)[:2] == '~/'
                and isinstance(node.elts[1], ast.Subscript)):
            pairs[node.elts[0].value] = ast.literal_eval(node.elts[1].slice)
    return pairs


def fleet_table():
    return {robot: ast.literal_eval(value)
            for robot, value in literal_table(tree_of(FLEET), 'ROBOTS').items()}


def test_fleet_launch_declares_one_parameter_file_per_robot():
    robots = fleet_table()
    assert len(robots) == 3 and len(set(robots.values())) == 3
    for name in robots.values():
        assert os.path.exists(os.path.join(CONFIG, name)), name
    # DeclareLaunchArgument(f'{robot}_params', ...) for each robot, read at launch time.
    tree = tree_of(FLEET)
    assert '_params' in strings(tree) and calls(tree, 'LaunchConfiguration')
    assert calls(tree, 'node_parameter_file')


def test_fleet_launch_remaps_the_same_topics_per_robot():
    tree = tree_of(FLEET)
    remaps = {suffix: ast.literal_eval(value)
              for suffix, value in literal_table(tree, 'REMAPS').items()}
    # robotN_command_topic, robotN_joint_trajectory_topic: as the single launch's arguments.
    assert {suffix: topic for suffix, (topic, _) in remaps.items()} == REMAPPED
    node_calls = [call for call in calls(tree, 'Node')
                  if any(k.arg == 'remappings' for k in call.keywords)]
    assert len(node_calls) == 1 and calls(tree, 'DeclareLaunchArgument')


def test_node_parameter_file_serves_any_name_and_namespace(tmp_path):
    for name in ('drone_altitude.yaml', 'planar_base.yaml'):
        source = os.path.join(CONFIG, name)
        for node_name in ('qeelgs', 'other'):
            copy = node_parameter_file(source, node_name, str(tmp_path))
            with open(copy, encoding='utf-8') as stream:
                assert stream.read().startswith('/**:')
            assert load_parameter_file(copy, node_name) == load_parameter_file(source)


@pytest.mark.ros
def test_three_namespaced_nodes_answer_with_their_own_models(ros, tmp_path):
    from qeelgs_interfaces.srv import ComputeSnr
    from support.ros_harness import NodeProcess, RosClient
    robots = fleet_table()
    processes = {robot: NodeProcess(node_parameter_file(os.path.join(CONFIG, name),
                                                        directory=str(tmp_path)),
                                    ros_args=['-r', f'__ns:=/{robot}'])
                 for robot, name in robots.items()}
    try:
        answers = {}
        for robot, process in processes.items():
            with RosClient(f'fleet_{robot}_client', target=f'/{robot}/qeelgs') as client:
                assert client.wait_ready(), process.stderr()
                answers[robot] = client.call(ComputeSnr, 'compute_snr')
        for robot, name in robots.items():
            expected = Solver(load_model(os.path.join(CONFIG, name))).snr()
            assert answers[robot].success, answers[robot].message
            assert answers[robot].r2 == expected.r2 and answers[robot].w_v_w == expected.w_v_w
        assert len({answer.w_v_w for answer in answers.values()}) == 3
        for robot, process in processes.items():
            assert process.stop() == 0, process.stderr()
    finally:
        for process in processes.values():
            process.cleanup()
