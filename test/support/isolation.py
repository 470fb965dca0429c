"""
The one ROS isolation rule of the tests and the long runs.

Every ROS context a test or a long run starts keeps DDS discovery on the
loopback interface (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, no static
peers) and uses the pytest run's own ``ROS_DOMAIN_ID`` so that concurrent runs
on one machine do not see each other's nodes: ``QEELGS_TEST_DOMAIN_ID`` when it
is set, else 1 + pid mod 101 (domains 1..101 stay clear of Linux's ephemeral
ports).  ``test/conftest.py`` applies it before anything imports rclpy; node
subprocesses and load-test workers inherit it through :func:`ros_env`.

No ROS import here: the rule holds before rclpy is loaded.
"""

import os

__all__ = ['DOMAIN_VARIABLE', 'isolate_ros', 'ros_env']

#: The environment variable that fixes the domain id of a run.
DOMAIN_VARIABLE = 'QEELGS_TEST_DOMAIN_ID'


def isolate_ros():
    """Keep this process's ROS traffic on loopback, in its own domain; return the domain id."""
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ.pop('ROS_STATIC_PEERS', None)
    domain = int(os.environ.get(DOMAIN_VARIABLE) or 1 + os.getpid() % 101)
    os.environ['ROS_DOMAIN_ID'] = str(domain)
    return domain


def ros_env(extra=None):
    """Return the environment of a ROS process started by a test (loopback, same domain)."""
    env = dict(os.environ)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env.pop('ROS_STATIC_PEERS', None)
    env['ROS_DOMAIN_ID'] = os.environ['ROS_DOMAIN_ID']
    env['PYTHONUNBUFFERED'] = '1'
    env.update(extra or {})
    return env
