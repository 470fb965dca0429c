"""
Every interface is the node's own: names, namespaces and remaps apply to all of them.

The nodes are started with ``-r`` rules (a service remap, ``__ns``,
``__node``) as ``ros2 run ... --ros-args -r ...`` would; the graph must list
the four services and both actions under the node itself (what ``ros2 node
info`` shows), no helper node, and each remapped name must answer.
"""

import os
import time

import pytest
from qeelgs_interfaces.srv import ComputeMinEnergy, ComputeProbability, ComputeSnr
from qeelgs_ros.engine import Solver
from qeelgs_ros.node.launch_params import node_parameter_file
from qeelgs_ros.params import load_model
from rclpy.impl.implementation_singleton import rclpy_implementation
from support.paths import CONFIG
from support.ros_harness import NodeProcess, RosClient, STARTUP_TIMEOUT

pytestmark = pytest.mark.ros

NODE_UNKNOWN = rclpy_implementation.NodeNameNonExistentError

DRONE = os.path.join(CONFIG, 'drone_altitude.yaml')
SERVICES = ('compute_min_energy', 'compute_snr', 'compute_probability', 'plan_trajectory')
ACTIONS = ('execute_plan', 'validate')
CASES = {
    'service-remap': (['-r', '/robot_a/qeelgs/compute_min_energy:=/planner/energy',
                       '-r', '__ns:=/robot_a'], '/robot_a', 'qeelgs'),
    'namespace': (['-r', '__ns:=/robot_b'], '/robot_b', 'qeelgs'),
    'node-name': (['-r', '__node:=other', '-r', '__ns:=/robot_c'], '/robot_c', 'other'),
}


@pytest.fixture(scope='module')
def processes(ros, tmp_path_factory):
    directory = str(tmp_path_factory.mktemp('names'))
    started = {key: NodeProcess(node_parameter_file(DRONE, name, directory), ros_args=args)
               for key, (args, _, name) in CASES.items()}
    yield started
    for process in started.values():
        code = process.stop()
        stderr = process.stderr()
        process.cleanup()
        assert code == 0, stderr


def services_of(client, name, namespace, timeout=STARTUP_TIMEOUT):
    """Wait until the node lists the action services; return its service names."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            names = {service for service, _ in
                     client.node.get_service_names_and_types_by_node(name, namespace)}
        except NODE_UNKNOWN:  # not discovered yet
            names = set()
        if f'{namespace}/{name}/validate/_action/send_goal' in names or (
                time.monotonic() > deadline):
            return names
        time.sleep(0.05)


@pytest.mark.parametrize('key', list(CASES))
def test_every_interface_is_on_the_node(processes, key):
    args, namespace, name = CASES[key]
    base = f'{namespace}/{name}'
    with RosClient(f'names_{key.replace("-", "_")}_client', target=base) as client:
        services = services_of(client, name, namespace)
        expected = {f'{base}/{service}' for service in SERVICES}
        if key == 'service-remap':
            expected = expected - {f'{base}/compute_min_energy'} | {'/planner/energy'}
        assert expected <= services, processes[key].stderr()
        for action in ACTIONS:
            assert f'{base}/{action}/_action/send_goal' in services
        assert not [node for node in client.node.get_node_names() if 'queries' in node]
        solver = Solver(load_model(DRONE))
        energy_name = '/planner/energy' if key == 'service-remap' else 'compute_min_energy'
        response = client.call(ComputeMinEnergy, energy_name,
                               ComputeMinEnergy.Request(p1=0.9, p0=0.7))
        assert response.success and response.e_min == solver.min_energy(p1=0.9, p0=0.7).e_min
        assert client.call(ComputeSnr, 'compute_snr').r2 == solver.snr().r2
        probability = client.call(ComputeProbability, 'compute_probability',
                                  ComputeProbability.Request(energy=1.0))
        assert probability.p1_max == solver.probability_at_energy(1.0).p1_max
    if key == 'service-remap':
        assert f'{base}/compute_min_energy' not in services
