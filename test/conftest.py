"""
Shared test setup: ROS isolation, the node fixtures, the long runs.

ROS isolation, before anything imports rclpy: :func:`support.isolation.isolate_ros`
(loopback discovery, the run's own ``ROS_DOMAIN_ID``; node subprocesses
inherit both).  BLAS runs on one thread, as in the node and the command line.

The ``node`` and ``client`` fixtures serve one node subprocess per test module
on the module's ``NODE_CONFIG`` (default ``config/drone_altitude.yaml``) and a
client that waits until the node's services and action are matched; a module
defining its own fixture of the same name overrides them.

Tests marked ``slow`` are the long runs (many thousand requests, full sweeps);
they run only when selected (``-m slow``), with their options in
``--fuzz-args``, ``--load-args``, ``--faults-args`` and ``--edge-args`` (one
string each, the options of that run; ``tools/*.py`` pass them).
"""

import shlex

import pytest
from qeelgs_ros.engine.threads import use_single_blas_thread
from support.isolation import isolate_ros

isolate_ros()

# The tests compute in-process with the kernels the node and the command line use.
use_single_blas_thread()

#: The options of the long runs, by run.
RUN_OPTIONS = ('fuzz', 'load', 'faults', 'edge')


def pytest_addoption(parser):
    """Register the options of the long runs."""
    group = parser.getgroup('qeelgs long runs (with -m slow)')
    for run in RUN_OPTIONS:
        group.addoption(f'--{run}-args', default='', metavar='ARGS',
                        help=f'options of the {run} long run, as one string')


def pytest_collection_modifyitems(config, items):
    """Skip the long runs unless the marker expression selects them."""
    if 'slow' in (config.getoption('markexpr') or ''):
        return
    skip = pytest.mark.skip(reason='long run: select it with -m slow')
    for item in items:
        if 'slow' in item.keywords:
            item.add_marker(skip)


@pytest.fixture(scope='session')
def run_args(request):
    """Return a function of a long run's name giving its argument list (``--<name>-args``)."""
    def split(name):
        return shlex.split(request.config.getoption(f'--{name}-args'))
    return split


@pytest.fixture(scope='session')
def ros():
    """Initialize rclpy once per pytest run (no signal handlers: Ctrl-C stays pytest's)."""
    rclpy = pytest.importorskip('rclpy')
    from rclpy.signals import SignalHandlerOptions
    rclpy.init(args=[], signal_handler_options=SignalHandlerOptions.NO)
    yield rclpy
    rclpy.try_shutdown()


@pytest.fixture(scope='module')
def node(ros, request):
    """
    Serve the module's node subprocess on the module's ``NODE_CONFIG``.

    On teardown it must stop with exit code 0 and a clean log
    (:func:`support.ros_harness.serve`).
    """
    from support.ros_harness import DRONE, serve
    yield from serve(getattr(request.module, 'NODE_CONFIG', DRONE))


@pytest.fixture(scope='module')
def client(node, request):
    """Yield a :class:`support.ros_harness.RosClient` of the module's node, once it serves."""
    from support.ros_harness import RosClient
    name = request.module.__name__.rpartition('.')[2]
    with RosClient(f'{name}_client') as ros_client:
        assert ros_client.wait_ready(), node.stderr()
        yield ros_client
