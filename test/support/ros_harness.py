"""
Test helpers: the node in a subprocess, and an rclpy client that spins in a background thread.

:class:`NodeProcess` starts ``qeelgs_node`` on a parameter file with DDS
discovery on loopback (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``) and the
pytest run's ``ROS_DOMAIN_ID``; its output goes to files so a chatty node
never blocks on a full pipe.  :class:`RosClient` owns one rclpy node and a
:class:`SingleThreadedExecutor` spinning in a thread; every call waits on a
future with a timeout (``call_async`` + an event), never on
``spin_until_future_complete``.

rclpy must already be initialized (the ``ros`` fixture of ``conftest.py``).
"""

import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time

from qeelgs_ros.node.qeelgs_node import Spinner
from rcl_interfaces.srv import DescribeParameters, GetParameters, SetParameters
from rcl_interfaces.srv import SetParametersAtomically
import rclpy
from rclpy.action import ActionClient
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from support.paths import ROOT

CONFIG = os.path.join(ROOT, 'config')
DRONE = os.path.join(CONFIG, 'drone_altitude.yaml')
PLANAR = os.path.join(CONFIG, 'planar_base.yaml')
MANIPULATOR = os.path.join(CONFIG, 'manipulator_joint_r.yaml')
#: Default wait for a service, an answer or a message [s]; generous for slow machines.
TIMEOUT = 20.0


def ros_env(extra=None):
    """Return the environment of a ROS process started by a test (loopback, own domain)."""
    env = dict(os.environ)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['ROS_DOMAIN_ID'] = os.environ['ROS_DOMAIN_ID']
    env['PYTHONUNBUFFERED'] = '1'
    env.update(extra or {})
    return env


def node_command():
    """Return the command that starts the node (``qeelgs_node`` when it is installed)."""
    script = shutil.which('qeelgs_node')
    if script:
        return [script]
    return [sys.executable, '-m', 'qeelgs_ros.node']


class NodeProcess:
    """
    ``qeelgs_node`` in a subprocess.

    Parameters
    ----------
    params_file : str, optional
        Parameter YAML (``--params-file``).
    parameters : dict, optional
        Extra ``-p name:=value`` overrides.
    ros_args : sequence of str
        More arguments after ``--ros-args``.

    """

    def __init__(self, params_file=DRONE, parameters=None, ros_args=()):
        self._dir = tempfile.mkdtemp(prefix='qeelgs_node_')
        self.stdout_path = os.path.join(self._dir, 'stdout.txt')
        self.stderr_path = os.path.join(self._dir, 'stderr.txt')
        args = ['--ros-args']
        if params_file:
            args += ['--params-file', params_file]
        for name, value in (parameters or {}).items():
            args += ['-p', f'{name}:={value}']
        args += list(ros_args)
        self.command = node_command() + args
        self._stdout = open(self.stdout_path, 'wb')
        self._stderr = open(self.stderr_path, 'wb')
        self.process = subprocess.Popen(self.command, stdout=self._stdout, stderr=self._stderr,
                                        stdin=subprocess.DEVNULL, env=ros_env(), cwd=ROOT)

    @property
    def alive(self):
        """Whether the process is still running."""
        return self.process.poll() is None

    def stderr(self):
        """Everything the node wrote to stderr so far."""
        with open(self.stderr_path, encoding='utf-8', errors='replace') as stream:
            return stream.read()

    def wait(self, timeout=TIMEOUT):
        """Wait for the process to exit on its own; return the exit code."""
        try:
            return self.process.wait(timeout)
        finally:
            self._close_files()

    def stop(self, sig=signal.SIGINT, timeout=TIMEOUT):
        """Send ``sig`` and wait for the exit; return the exit code (killed on a timeout)."""
        if self.alive:
            self.process.send_signal(sig)
        try:
            return self.process.wait(timeout)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()
            raise
        finally:
            self._close_files()

    def _close_files(self):
        for stream in (self._stdout, self._stderr):
            if not stream.closed:
                stream.close()

    def cleanup(self):
        """Stop the node if needed and remove its output files."""
        try:
            if self.alive:
                self.stop()
        finally:
            shutil.rmtree(self._dir, ignore_errors=True)


#: Words that must not appear in a node's log after a test module.
LOG_ALARMS = ('Traceback', 'terminate called', 'internal error', 'Segmentation fault')


def serve(config=DRONE):
    """
    Run a node subprocess on ``config`` for a module-scoped fixture (``yield from``).

    On teardown the node must stop with exit code 0 and a log free of
    :data:`LOG_ALARMS`.
    """
    process = NodeProcess(config)
    yield process
    code = process.stop()
    stderr = process.stderr()
    process.cleanup()
    assert code == 0, stderr
    assert not [word for word in LOG_ALARMS if word in stderr], stderr


def wait_future(future, timeout=TIMEOUT):
    """Wait for an rclpy future completed by another thread; return its result."""
    done = threading.Event()
    future.add_done_callback(lambda _: done.set())
    if not future.done() and not done.wait(timeout):
        raise TimeoutError('no answer within %.1f s' % timeout)
    if future.exception() is not None:
        raise future.exception()
    return future.result()


class Collector:
    """The messages of one subscription, with waiting helpers (thread-safe)."""

    def __init__(self):
        self._condition = threading.Condition()
        self.messages = []
        self.infos = []

    def __call__(self, msg, info=None):
        with self._condition:
            self.messages.append(msg)
            self.infos.append(info)
            self._condition.notify_all()

    def wait_for(self, predicate, timeout=TIMEOUT):
        """Wait until ``predicate(messages)`` holds; return whether it did."""
        with self._condition:
            return self._condition.wait_for(lambda: predicate(self.messages), timeout)

    def wait_count(self, count, timeout=TIMEOUT):
        """Wait for at least ``count`` messages; return whether they came."""
        return self.wait_for(lambda messages: len(messages) >= count, timeout)

    def snapshot(self):
        """Return a copy of the messages received so far."""
        with self._condition:
            return list(self.messages)


class RosClient:
    """
    An rclpy node spinning in a background thread, with blocking helpers.

    Use as a context manager, or call :meth:`close`.
    """

    def __init__(self, name='qeelgs_test_client', target='/qeelgs'):
        self.target = target
        self.node = rclpy.create_node(name)
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self._clients = {}
        self._actions = {}
        self._spinner = Spinner(self.executor, self.node, name)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self):
        """Stop spinning, join the thread, shut the executor down, destroy the node."""
        self._spinner.stop()
        self.executor.shutdown()
        for action in self._actions.values():
            action.destroy()
        self.node.destroy_node()

    # -- services ----------------------------------------------------------------

    def client(self, srv_type, name):
        """Return a (cached) client of ``name``; a relative name is under the target node."""
        name = name if name.startswith('/') else f'{self.target}/{name}'
        key = (srv_type, name)
        if key not in self._clients:
            self._clients[key] = self.node.create_client(srv_type, name)
        return self._clients[key]

    def wait_for_service(self, srv_type, name, timeout=TIMEOUT):
        """Poll (every 10 ms) until the service is ready; return whether it is."""
        client = self.client(srv_type, name)
        deadline = time.monotonic() + timeout
        while not client.service_is_ready():
            if time.monotonic() > deadline:
                return False
            time.sleep(0.01)
        return True

    def call(self, srv_type, name, request=None, timeout=TIMEOUT):
        """Call a service and return the response (TimeoutError when none comes)."""
        if not self.wait_for_service(srv_type, name, timeout):
            raise TimeoutError(f'service {name} not available within {timeout} s')
        client = self.client(srv_type, name)
        response = client.call(request if request is not None else srv_type.Request(),
                               timeout_sec=timeout)
        if response is None:
            raise TimeoutError(f'no response from {name} within {timeout} s')
        return response

    def wait_answering(self, timeout=TIMEOUT):
        """
        Call ``~/compute_snr`` with short timeouts until an answer comes; return whether it did.

        After a restart a request can be sent before the new server is matched and
        be lost; retrying with a short timeout avoids waiting the full timeout.
        """
        from qeelgs_interfaces.srv import ComputeSnr
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                self.call(ComputeSnr, 'compute_snr', timeout=1.0)
                return True
            except TimeoutError:
                continue
        return False

    # -- parameters --------------------------------------------------------------

    @staticmethod
    def parameter_msgs(values):
        """Parameter messages from ``{name: value}`` or a list of :class:`Parameter`."""
        if isinstance(values, dict):
            values = [value if isinstance(value, Parameter) else Parameter(name, value=value)
                      for name, value in values.items()]
        return [parameter.to_parameter_msg() for parameter in values]

    def set_parameters_atomically(self, values):
        """``~/set_parameters_atomically``; returns the SetParametersResult."""
        request = SetParametersAtomically.Request(parameters=self.parameter_msgs(values))
        return self.call(SetParametersAtomically, 'set_parameters_atomically', request).result

    def set_parameters(self, values):
        """``~/set_parameters`` (one at a time); returns the list of SetParametersResult."""
        request = SetParameters.Request(parameters=self.parameter_msgs(values))
        return self.call(SetParameters, 'set_parameters', request).results

    def get_parameters(self, names):
        """``~/get_parameters``; returns ``{name: (type, value)}``."""
        response = self.call(GetParameters, 'get_parameters', GetParameters.Request(names=names))
        out = {}
        for name, value in zip(names, response.values):
            parameter = Parameter.from_parameter_msg(_named(name, value))
            plain = parameter.value
            if not isinstance(plain, (str, bytes)) and hasattr(plain, '__len__'):
                plain = list(plain)
            out[name] = (value.type, plain)
        return out

    def describe_parameters(self, names):
        """``~/describe_parameters``; returns the descriptors by name."""
        response = self.call(DescribeParameters, 'describe_parameters',
                             DescribeParameters.Request(names=names))
        return {d.name: d for d in response.descriptors}

    # -- topics ------------------------------------------------------------------

    def collect(self, msg_type, topic, qos, with_info=False):
        """Subscribe and return a :class:`Collector` of the messages."""
        collector = Collector()
        if with_info:
            callback = collector
        else:
            def callback(msg):
                collector(msg)
        collector.subscription = self.node.create_subscription(msg_type, topic, callback, qos)
        return collector

    def drop(self, collector):
        """Destroy a collector's subscription."""
        self.node.destroy_subscription(collector.subscription)

    # -- actions -----------------------------------------------------------------

    def action(self, action_type, name):
        """Return a (cached) action client; a relative name is under the target node."""
        name = name if name.startswith('/') else f'{self.target}/{name}'
        key = (action_type, name)
        if key not in self._actions:
            self._actions[key] = ActionClient(self.node, action_type, name)
        return self._actions[key]

    def in_spin_thread(self, function, *args, timeout=TIMEOUT, **kwargs):
        """
        Call ``function`` in the executor's thread and return what it returns.

        rclpy's ActionClient stores the future of a goal, cancel or result
        request only after sending it, without a lock: an answer that comes
        back at once can be handled by the spinning thread first and is then
        dropped ("Ignoring unexpected goal response").  Sending from the
        spinning thread itself closes that window.
        """
        return wait_future(self.executor.create_task(function, *args, **kwargs), timeout)

    def send_goal(self, action_type, name, goal, feedback=None, timeout=TIMEOUT):
        """Send a goal and return the accepted goal handle."""
        client = self.action(action_type, name)
        if not client.wait_for_server(timeout_sec=timeout):
            raise TimeoutError(f'action {name} not available within {timeout} s')
        future = self.in_spin_thread(client.send_goal_async, goal, feedback_callback=feedback)
        handle = wait_future(future, timeout)
        if not handle.accepted:
            raise AssertionError('goal rejected')
        return handle

    def cancel(self, handle, timeout=TIMEOUT):
        """Request the cancel of a goal; return the CancelGoal response."""
        return wait_future(self.in_spin_thread(handle.cancel_goal_async), timeout)

    def result(self, handle, timeout=TIMEOUT):
        """Wait for a goal's result; return the GetResult response (status, result)."""
        return wait_future(self.in_spin_thread(handle.get_result_async), timeout)


def _named(name, value):
    from rcl_interfaces.msg import Parameter as ParameterMsg
    return ParameterMsg(name=name, value=value)
