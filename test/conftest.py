"""
Shared test setup.

ROS isolation, before anything imports rclpy: DDS discovery stays on the
loopback interface, and each pytest run uses its own ``ROS_DOMAIN_ID``
(1..101, from the process id; ``QEELGS_TEST_DOMAIN_ID`` overrides it) so that
concurrent runs on one machine do not see each other's nodes.  Node
subprocesses inherit both (``node_harness.ros_env``).  BLAS runs on one
thread, as in the node and the command line.
"""

import os

import pytest
from qeelgs_ros.engine.threads import use_single_blas_thread

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ['ROS_DOMAIN_ID'] = os.environ.get('QEELGS_TEST_DOMAIN_ID') or str(1 + os.getpid() % 101)

# The tests compute in-process with the kernels the node and the command line use.
use_single_blas_thread()


@pytest.fixture(scope='session')
def ros():
    """Initialize rclpy once per pytest run (no signal handlers: Ctrl-C stays pytest's)."""
    rclpy = pytest.importorskip('rclpy')
    from rclpy.signals import SignalHandlerOptions
    rclpy.init(args=[], signal_handler_options=SignalHandlerOptions.NO)
    yield rclpy
    rclpy.try_shutdown()
