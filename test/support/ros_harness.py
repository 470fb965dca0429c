"""
Test helpers: the node in a subprocess, and an rclpy client that spins in a background thread.

:class:`NodeProcess` starts ``qeelgs_node`` on a parameter file in the run's
isolated ROS environment (:mod:`support.isolation`); its output goes to files
so a chatty node never blocks on a full pipe.  :class:`RosClient` owns one
rclpy node and a :class:`SingleThreadedExecutor` spinning in a thread; every
call waits on a future with a timeout (``call_async`` + an event), never on
``spin_until_future_complete``, and every action request goes through
:class:`SafeActionClient`.  The timeouts are generous bounds for a fully
loaded machine (``QEELGS_TEST_TIMEOUT_SCALE`` scales them); passing tests never
wait them out.

A node restarted by a test (:meth:`NodeProcess.restart`) takes as long to come
up as a new one; :meth:`RosClient.wait_answering` forgets the clients matched to
the old node and retries with growing timeouts until the new one answers.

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

from qeelgs_ros.node.spinning import Spinner
from rcl_interfaces.srv import DescribeParameters, GetParameters, SetParameters
from rcl_interfaces.srv import SetParametersAtomically
import rclpy
from rclpy.action import ActionClient
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from support.isolation import ros_env
from support.paths import CONFIG, ROOT

DRONE = os.path.join(CONFIG, 'drone_altitude.yaml')
PLANAR = os.path.join(CONFIG, 'planar_base.yaml')
MANIPULATOR = os.path.join(CONFIG, 'manipulator_joint_r.yaml')
_SCALE = float(os.environ.get('QEELGS_TEST_TIMEOUT_SCALE') or 1.0)
#: Default wait for a service, an answer or a message [s].
TIMEOUT = 60.0 * _SCALE
#: Wait for a node started or restarted by a test to answer [s]: a loaded machine can take
#: tens of seconds to import numpy, scipy and rclpy in a new process.
STARTUP_TIMEOUT = 180.0 * _SCALE
#: Wait for a node to exit after SIGINT [s].
STOP_TIMEOUT = 60.0 * _SCALE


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
        self._start()

    def _start(self):
        self._stdout = open(self.stdout_path, 'ab')
        self._stderr = open(self.stderr_path, 'ab')
        self.process = subprocess.Popen(self.command, stdout=self._stdout, stderr=self._stderr,
                                        stdin=subprocess.DEVNULL, env=ros_env(), cwd=ROOT)

    def restart(self):
        """
        Stop the node (SIGINT) and start it again with the same command; return the exit code.

        The logs of both runs are kept, one after the other.  A client of the
        old node must call :meth:`RosClient.wait_answering` before using the
        new one.
        """
        code = self.stop()
        self._start()
        return code

    @property
    def alive(self):
        """Whether the process is still running."""
        return self.process.poll() is None

    def stderr(self):
        """Everything the node wrote to stderr so far."""
        with open(self.stderr_path, encoding='utf-8', errors='replace') as stream:
            return stream.read()

    def wait(self, timeout=STOP_TIMEOUT):
        """Wait for the process to exit on its own; return the exit code."""
        try:
            return self.process.wait(timeout)
        finally:
            self._close_files()

    def stop(self, sig=signal.SIGINT, timeout=STOP_TIMEOUT):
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

    def wait_matched(self, count=1, timeout=TIMEOUT):
        """
        Wait until the subscription sees ``count`` publishers; return whether it does.

        The publishers' writers may reach it only later (:mod:`support.command_fence`).
        """
        deadline = time.monotonic() + timeout
        while self.subscription.get_publisher_count() < count:
            if time.monotonic() > deadline:
                return False
            time.sleep(0.01)
        return True

    def clear(self):
        """Forget the messages received so far."""
        with self._condition:
            self.messages.clear()
            self.infos.clear()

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

    def wait_ready(self, timeout=STARTUP_TIMEOUT):
        """
        Wait until the node's four services and its ExecutePlan server are matched.

        Returns whether they are; no request is sent (the node's counters stay as they are).
        """
        from qeelgs_interfaces.action import ExecutePlan
        from qeelgs_interfaces.srv import ComputeMinEnergy, ComputeProbability, ComputeSnr
        from qeelgs_interfaces.srv import PlanTrajectory
        deadline = time.monotonic() + timeout
        services = {'compute_min_energy': ComputeMinEnergy, 'compute_snr': ComputeSnr,
                    'compute_probability': ComputeProbability,
                    'plan_trajectory': PlanTrajectory}
        for name, srv_type in services.items():
            if not self.wait_for_service(srv_type, name, max(deadline - time.monotonic(), 0.0)):
                return False
        action = self.action(ExecutePlan, 'execute_plan')
        return action.wait_for_server(timeout_sec=max(deadline - time.monotonic(), 0.0))

    def forget_servers(self):
        """
        Destroy every cached service and action client (the next call makes new ones).

        After the node restarts, a client made before can still count the old
        server as matched and send its request into the void; a new client
        matches the new server only.
        """
        for client in self._clients.values():
            self.node.destroy_client(client)
        for action in self._actions.values():
            action.destroy()
        self._clients.clear()
        self._actions.clear()

    def wait_answering(self, timeout=STARTUP_TIMEOUT):
        """
        Wait until a (re)started node answers ``~/compute_snr``; return whether it did.

        The clients of a previous node are forgotten first
        (:meth:`forget_servers`).  A request sent before the new server has
        matched the client can be lost, so the calls have short timeouts that
        grow (0.5 s doubling up to 8 s) until ``timeout`` is spent.
        """
        from qeelgs_interfaces.srv import ComputeSnr
        self.forget_servers()
        deadline = time.monotonic() + timeout
        attempt = 0.5
        while time.monotonic() < deadline:
            try:
                self.call(ComputeSnr, 'compute_snr', timeout=attempt)
                return True
            except TimeoutError:
                attempt = min(2.0 * attempt, 8.0)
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
        """Return a (cached) :class:`SafeActionClient`; a relative name is under the target."""
        name = name if name.startswith('/') else f'{self.target}/{name}'
        key = (action_type, name)
        if key not in self._actions:
            self._actions[key] = SafeActionClient(self.node, action_type, name)
        return self._actions[key]

    def send_goal(self, action_type, name, goal, feedback=None, timeout=TIMEOUT):
        """Wait for the action server, send a goal and return the accepted goal handle."""
        client = self.action(action_type, name)
        if not client.wait_for_server(timeout_sec=timeout):
            raise TimeoutError(f'action {name} not available within {timeout} s')
        handle = wait_future(client.send_goal_async(goal, feedback_callback=feedback), timeout)
        if not handle.accepted:
            raise AssertionError('goal rejected')
        return handle

    def cancel(self, handle, timeout=TIMEOUT):
        """Request the cancel of a goal; return the CancelGoal response."""
        return wait_future(handle.cancel_goal_async(), timeout)

    def result(self, handle, timeout=TIMEOUT):
        """Wait for a goal's result; return the GetResult response (status, result)."""
        return wait_future(handle.get_result_async(), timeout)


class SafeActionClient(ActionClient):
    """
    An ActionClient whose requests cannot lose their response to the spinning thread.

    rclpy (Jazzy) stores the future of a goal, cancel or result request only
    after sending it, without a lock: an executor spinning in another thread
    can take the response first, log "Ignoring unexpected goal response" and
    leave the future pending forever.  Here sending and storing happen under
    one lock that :meth:`execute` also takes, so a response is handled only
    after its future exists, whichever thread sends.
    """

    def __init__(self, *args, **options):
        super().__init__(*args, **options)
        self._send_lock = threading.Lock()

    def send_goal_async(self, *args, **options):
        """Send a goal (see :class:`ActionClient`) with its future stored under the lock."""
        with self._send_lock:
            return super().send_goal_async(*args, **options)

    def _cancel_goal_async(self, goal_handle):
        with self._send_lock:
            return super()._cancel_goal_async(goal_handle)

    def _get_result_async(self, goal_handle):
        with self._send_lock:
            return super()._get_result_async(goal_handle)

    async def execute(self, taken_data):
        """Handle taken responses once every request being sent has stored its future."""
        with self._send_lock:
            pass
        await super().execute(taken_data)


def _named(name, value):
    from rcl_interfaces.msg import Parameter as ParameterMsg
    return ParameterMsg(name=name, value=value)
