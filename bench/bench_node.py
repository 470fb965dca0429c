#!/usr/bin/env python3
"""
Benchmark of the ROS node: round-trip latency, throughput and command-stream jitter.

Usage (from the repository root, after ``source scripts/env.sh``)::

    python bench/bench_node.py            # full run, about a minute
    python bench/bench_node.py --quick    # reduced repetitions, about 20 s

Four measurements, in one run:

* **Latency.**  ``~/compute_min_energy`` of the real node (drone model, its
  Gramians cached) against a bare rclpy service of the same type whose
  callback only sets ``success``, served by a SingleThreadedExecutor in a
  background thread (its own process, the service on a node of its own,
  :class:`qeelgs_ros.node.spinning.Spinner`).  The node serves its scalar
  queries on itself: their callback group is served by a GroupExecutor (a
  SingleThreadedExecutor that waits on that group only) in a thread of its
  own, while the node's MultiThreadedExecutor serves everything else.  One client node spins a
  SingleThreadedExecutor in a background thread and calls ``Client.call``
  (``call_async`` + an event) back to back.
  The two servers are measured interleaved call by call (alternating which
  goes first), so both see the same machine load; each rep gives p50 and p99
  of its round trips per server, and the ratio node / bare is formed per rep
  and summarized by median and min-max over the reps.
* **Throughput.**  1, 4 and 8 concurrent clients, each a separate *process*
  (its own context, executor and GIL) calling back to back for a fixed time
  after a common start signal; requests per second summed over the clients.
* **Jitter.**  An ExecutePlan goal at 100 Hz (dt = 10 ms); the gaps between
  the DDS source timestamps of consecutive ``~/control_command`` messages are
  compared with dt (p50, p99 and max of ``|gap - dt|``), and so are the gaps
  of the receive timestamps.
* **Lateness.**  The command stream at 100 Hz and 1 kHz, idle and with 8
  query clients, against a bare rclpy timer in the same run (see the
  lateness section below; also alone: ``--lateness``, other loads with
  ``--clients 0,8,16``).

Every process uses ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and a
``ROS_DOMAIN_ID`` of this run (``QEELGS_BENCH_DOMAIN_ID`` when set, else one
from the process id, never the inherited one).
BLAS settings such as ``OPENBLAS_CORETYPE`` are reported, never changed.
"""

import json
import math
import os
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

from bench import common  # noqa: E402 - needs ROOT on sys.path

PARAMS = os.path.join(ROOT, 'config', 'drone_altitude.yaml')
NODE = '/qeelgs'
BARE = '/qeelgs_bench_bare'
SERVICE = 'compute_min_energy'
#: Target: p50 round trip of the node at most this many times the bare service's.
TARGET_P50_RATIO = 1.15
TIMEOUT = 30.0
JITTER_DT = 0.01
#: The ROS domain of a run when set (else one from the process id, never the inherited one).
DOMAIN_VARIABLE = 'QEELGS_BENCH_DOMAIN_ID'


def _domain_id():
    given = os.environ.get(DOMAIN_VARIABLE)
    if given:
        return given
    inherited = os.environ.get('ROS_DOMAIN_ID')
    domain = 1 + (os.getpid() * 7919) % 101
    if inherited and str(domain) == inherited:
        domain = 1 + domain % 101
    return str(domain)


def _env(domain):
    env = dict(os.environ)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['ROS_DOMAIN_ID'] = domain
    env['PYTHONUNBUFFERED'] = '1'
    return env


def _start(command, env, log):
    return subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT,
                            stdin=subprocess.DEVNULL, env=env, cwd=ROOT)


def _stop(process, timeout=20.0):
    if process.poll() is None:
        process.send_signal(signal.SIGINT)
    try:
        return process.wait(timeout)
    except subprocess.TimeoutExpired:
        process.kill()
        return process.wait()


def _node_command():
    script = shutil.which('qeelgs_node')
    command = [script] if script else [sys.executable, '-m', 'qeelgs_ros.node']
    return command + ['--ros-args', '--params-file', PARAMS]


def _percentiles(samples):
    import numpy as np
    values = np.asarray(samples, dtype=float)
    return {'p50': float(np.percentile(values, 50)), 'p99': float(np.percentile(values, 99)),
            'max': float(values.max()), 'mean': float(values.mean()), 'n': int(values.size)}


class _Session:
    """
    A run's node on a ROS domain of its own, its helper processes and a client (``with``).

    On entry this process's environment gets the run's ``ROS_DOMAIN_ID`` and
    loopback discovery (restored on exit), the node starts with ``node_args``,
    and :attr:`client` (a :class:`_Client` in a context of its own) is ready;
    on exit the client and every process started here stop, and
    :attr:`exit_codes` holds their exit codes by name.
    """

    def __init__(self, name, node_args=()):
        self.name, self.node_args = name, list(node_args)
        self.domain = _domain_id()
        self.env = _env(self.domain)
        self.client, self.exit_codes = None, {}
        self._processes, self._logs, self._context = {}, [], None

    def start(self, name, command):
        """Start the helper process ``name`` (its output in a log of the run)."""
        log = open(os.path.join(self._log_dir.name, f'{name}.log'), 'wb')
        self._logs.append(log)
        self._processes[name] = _start(command, self.env, log)

    def __enter__(self):
        import rclpy
        from rclpy.context import Context
        from rclpy.signals import SignalHandlerOptions
        names = ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE')
        self._saved = {key: os.environ.get(key) for key in names}
        os.environ.update({'ROS_DOMAIN_ID': self.domain,
                           'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'})
        self._log_dir = tempfile.TemporaryDirectory(prefix=f'qeelgs_bench_{self.name}_')
        try:
            self.start('node', _node_command() + self.node_args)
            self._context = Context()
            rclpy.init(args=[], context=self._context,
                       signal_handler_options=SignalHandlerOptions.NO)
            self.client = _Client(f'qeelgs_bench_{self.name}_{os.getpid()}',
                                  context=self._context)
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self

    def __exit__(self, *exc_info):
        import rclpy
        if self.client is not None:
            self.client.close()
        if self._context is not None:
            rclpy.try_shutdown(context=self._context)
        self.exit_codes = {name: _stop(process) for name, process in self._processes.items()}
        for log in self._logs:
            log.close()
        self._log_dir.cleanup()
        for key, value in self._saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value
        return False


# -- the bare service (run in its own process) ----------------------------------------------

def serve_bare():
    """Serve ``/qeelgs_bench_bare/compute_min_energy`` with a trivial callback until SIGINT."""
    from qeelgs_interfaces.srv import ComputeMinEnergy
    import rclpy
    from rclpy.callback_groups import ReentrantCallbackGroup
    from rclpy.executors import SingleThreadedExecutor

    from qeelgs_ros.node.spinning import Spinner

    def trivial(request, response):
        response.success = True
        return response

    rclpy.init()
    node = rclpy.create_node(BARE.lstrip('/'))
    node.create_service(ComputeMinEnergy, f'~/{SERVICE}', trivial,
                        callback_group=ReentrantCallbackGroup())
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    spinner = Spinner(executor, node, 'bare-queries')
    try:
        while rclpy.ok():
            time.sleep(0.1)
    except KeyboardInterrupt:
        pass
    finally:
        spinner.stop()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


# -- one load client (run in its own process) ------------------------------------------------

class _Client:
    """A client node with a SingleThreadedExecutor spinning in a background thread."""

    def __init__(self, name, context=None):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        from qeelgs_ros.node.spinning import Spinner
        self.node = rclpy.create_node(name, context=context, start_parameter_services=False,
                                      enable_rosout=False)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.spinner = Spinner(self.executor, self.node, name)

    def service(self, name):
        from qeelgs_interfaces.srv import ComputeMinEnergy
        client = self.node.create_client(ComputeMinEnergy, name)
        deadline = time.monotonic() + TIMEOUT
        while not client.service_is_ready():
            if time.monotonic() > deadline:
                raise TimeoutError(f'{name} is not available')
            time.sleep(0.01)
        return client

    def destroy(self, action, subscriptions):
        """Destroy an action client and subscriptions in the spinning thread (not mid-wait)."""
        def destroy():
            action.destroy()
            for subscription in subscriptions:
                self.node.destroy_subscription(subscription)
        _wait(self.executor.create_task(destroy))

    def close(self):
        self.spinner.stop()
        self.executor.shutdown()
        self.node.destroy_node()


def _request():
    from qeelgs_interfaces.srv import ComputeMinEnergy
    return ComputeMinEnergy.Request(p1=0.9, p0=0.7)


def load_client(service, duration):
    """Wait for 'go' on stdin, call ``service`` back to back for ``duration`` s; print counts."""
    import rclpy
    rclpy.init(args=[])
    client = _Client(f'qeelgs_bench_load_{os.getpid()}')
    try:
        target = client.service(service)
        request = _request()
        for _ in range(20):
            target.call(request, timeout_sec=TIMEOUT)
        print('ready', flush=True)
        sys.stdin.readline()
        count = errors = 0
        start = time.perf_counter()
        end = start + duration
        while time.perf_counter() < end:
            response = target.call(request, timeout_sec=TIMEOUT)
            if response is not None and response.success:
                count += 1
            else:
                errors += 1
        elapsed = time.perf_counter() - start
        print(json.dumps({'count': count, 'errors': errors, 'elapsed_s': elapsed}), flush=True)
    finally:
        client.close()
        rclpy.try_shutdown()
    return 0


# -- measurements ----------------------------------------------------------------------------

def _latency(client, reps, calls):
    targets = {'node': client.service(f'{NODE}/{SERVICE}'),
               'bare': client.service(f'{BARE}/{SERVICE}')}
    request = _request()
    for target in targets.values():
        for _ in range(100):
            if target.call(request, timeout_sec=TIMEOUT) is None:
                raise TimeoutError('warm-up call timed out')
    per_rep = {name: [] for name in targets}
    order = list(targets)
    for rep in range(reps):
        times = {name: [] for name in targets}
        for index in range(calls):
            # Call by call, in alternating order: both servers see the same machine load.
            for name in order[index % 2:] + order[:index % 2]:
                start = time.perf_counter()
                response = targets[name].call(request, timeout_sec=TIMEOUT)
                times[name].append(time.perf_counter() - start)
                if response is None or not response.success:
                    raise RuntimeError(f'{name}: call failed')
        for name in targets:
            per_rep[name].append(_percentiles(times[name]))
    out = {}
    for name, stats in per_rep.items():
        out[name] = {'p50_s': common.summarize([s['p50'] for s in stats]),
                     'p99_s': common.summarize([s['p99'] for s in stats]),
                     'mean_s': common.summarize([s['mean'] for s in stats])}
    out['ratio_p50'] = common.summarize([a['p50'] / b['p50']
                                         for a, b in zip(per_rep['node'], per_rep['bare'])])
    out['ratio_p99'] = common.summarize([a['p99'] / b['p99']
                                         for a, b in zip(per_rep['node'], per_rep['bare'])])
    out['reps'], out['calls_per_rep'] = reps, calls
    return out


def _throughput(service, clients, duration, env):
    command = [sys.executable, os.path.abspath(__file__), '--load-client', service,
               '--duration', repr(duration)]
    processes = [subprocess.Popen(command, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                  stderr=subprocess.DEVNULL, env=env, cwd=ROOT, text=True)
                 for _ in range(clients)]
    try:
        for process in processes:
            line = process.stdout.readline().strip()
            if line != 'ready':
                raise RuntimeError(f'load client did not start ({line!r})')
        for process in processes:
            process.stdin.write('go\n')
            process.stdin.flush()
        reports = []
        for process in processes:
            out, _ = process.communicate(timeout=duration + TIMEOUT)
            reports.append(json.loads(out.strip().splitlines()[-1]))
    finally:
        for process in processes:
            if process.poll() is None:
                process.kill()
                process.wait()
    rate = sum(r['count'] / r['elapsed_s'] for r in reports)
    return {'clients': clients, 'requests_per_s': rate,
            'requests': sum(r['count'] for r in reports),
            'errors': sum(r['errors'] for r in reports), 'duration_s': duration,
            'per_client_per_s': [r['count'] / r['elapsed_s'] for r in reports]}


def _throughput_row(server, service, clients, duration, env):
    """One throughput measurement; a failure is recorded, not raised."""
    try:
        row = _throughput(service, clients, duration, env)
    except (RuntimeError, TimeoutError, ValueError, IndexError,
            subprocess.TimeoutExpired) as error:
        row = {'clients': clients, 'requests_per_s': float('nan'),
               'error': f'{type(error).__name__}: {error}'}
    row['server'] = server
    return row


def _wait(future, timeout=TIMEOUT):
    """Wait for an rclpy future completed by the spinning thread; return its result."""
    done = threading.Event()
    future.add_done_callback(lambda _: done.set())
    if not future.done() and not done.wait(timeout):
        raise TimeoutError(f'no answer within {timeout} s')
    return future.result()


def _jitter(client, horizon):
    from qeelgs_interfaces.action import ExecutePlan
    from rclpy.action import ActionClient
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Float64MultiArray

    stamps = []

    def on_command(msg, info):
        stamps.append((info['source_timestamp'], info['received_timestamp']))

    subscription = client.node.create_subscription(
        Float64MultiArray, f'{NODE}/control_command', on_command,
        QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
    action = ActionClient(client.node, ExecutePlan, f'{NODE}/execute_plan')
    try:
        if not action.wait_for_server(timeout_sec=TIMEOUT):
            raise TimeoutError('execute_plan is not available')
        time.sleep(0.5)  # let the subscription match
        goal = ExecutePlan.Goal(p1=0.9, p0=0.7, horizon=horizon, sample_time=JITTER_DT)
        # Sent from the spinning thread: rclpy's ActionClient records a request's
        # future only after sending it (no lock), so a fast answer could be dropped.
        handle = _wait(_wait(client.executor.create_task(action.send_goal_async, goal)))
        result = _wait(_wait(client.executor.create_task(handle.get_result_async)),
                       horizon + TIMEOUT)
        steps = result.result.steps_published
        deadline = time.monotonic() + 2.0
        while len(stamps) < steps and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        client.destroy(action, [subscription])
    out = {'dt_s': JITTER_DT, 'steps': steps, 'received': len(stamps)}
    for index, label in ((0, 'source'), (1, 'received')):
        times = [s[index] * 1e-9 for s in stamps]
        errors = [abs(b - a - JITTER_DT) for a, b in zip(times, times[1:])]
        out[f'{label}_gap_error_s'] = _percentiles(errors) if errors else None
    return out


def run(quick=False):
    """
    Run the node benchmark; return a JSON-able record.

    Parameters
    ----------
    quick : bool
        Fewer repetitions, shorter loads, 1 and 4 clients only.

    Returns
    -------
    dict
        ``latency``, ``throughput``, ``jitter``, ``targets``, ``rows``, ``summary``,
        ``environment``.

    """
    reps, calls = (3, 150) if quick else (7, 500)
    levels = (1, 4) if quick else (1, 4, 8)
    duration = 1.5 if quick else 4.0
    horizon = 1.0 if quick else 3.0
    with _Session('node') as session:
        session.start('bare', [sys.executable, os.path.abspath(__file__), '--bare-server'])
        latency = _latency(session.client, reps, calls)
        servers = (('node', NODE),) if quick else (('node', NODE), ('bare', BARE))
        throughput = [_throughput_row(server, f'{prefix}/{SERVICE}', k, duration, session.env)
                      for server, prefix in servers for k in levels]
        jitter = _jitter(session.client, horizon)
    codes, domain = session.exit_codes, session.domain

    ratio = latency['ratio_p50']['median']
    four = next((r['requests_per_s'] for r in throughput
                 if r['clients'] == 4 and r['server'] == 'node'), None)
    targets = [common.target(
        'node_p50_ratio', 'p50 round trip of ~/compute_min_energy (cached) / bare rclpy service',
        ratio, TARGET_P50_RATIO, 'ratio',
        basis=f'median over {reps} reps of {calls} calls to each, interleaved call by call')]
    rows = []
    for name in ('node', 'bare'):
        rows.append({'measure': f'round trip, {name}', 'p50_ms': latency[name]['p50_s']['median']
                     * 1e3, 'p99_ms': latency[name]['p99_s']['median'] * 1e3})
    rows.append({'measure': 'ratio node / bare', 'p50_ms': ratio,
                 'p99_ms': latency['ratio_p99']['median']})
    for row in throughput:
        rows.append({'measure': f"{row['server']}, {row['clients']} client process(es)",
                     'requests_per_s': row['requests_per_s']})
    source = jitter.get('source_gap_error_s') or {}
    rows.append({'measure': f'command stream at {1 / JITTER_DT:g} Hz, |gap - dt| (source stamps)',
                 'p50_ms': source.get('p50', float('nan')) * 1e3,
                 'p99_ms': source.get('p99', float('nan')) * 1e3,
                 'max_ms': source.get('max', float('nan')) * 1e3})
    summary = (f'p50 round trip {latency["node"]["p50_s"]["median"] * 1e3:.3f} ms (node) vs '
               f'{latency["bare"]["p50_s"]["median"] * 1e3:.3f} ms (bare), ratio {ratio:.3f} '
               f'(min {latency["ratio_p50"]["min"]:.3f}, max {latency["ratio_p50"]["max"]:.3f}; '
               f'target <= {TARGET_P50_RATIO}); '
               + (f'{four:.0f} requests/s with 4 client processes; ' if four else '')
               + f'command stream at 100 Hz: p99 |gap - dt| {source.get("p99", 0) * 1e3:.3f} ms')
    env_record = common.environment()
    # The command-stream lateness, with a node of its own (joints set), in the same section.
    lateness = run_lateness(quick=quick)
    targets += lateness['targets']
    rows += lateness['rows']
    summary += '; command lateness: ' + lateness['summary']
    return {
        'summary': summary,
        'lateness': lateness,
        'targets': targets,
        'rows': rows,
        'latency': latency,
        'throughput': throughput,
        'throughput_clients_are': 'processes',
        'jitter': jitter,
        'executor': ('servers: the qeelgs node serves its scalar queries on itself, their '
                     'callback group waited on by a GroupExecutor (a SingleThreadedExecutor) in '
                     'a thread of its own; the bare service on a node of its own spun by a '
                     'SingleThreadedExecutor; client: SingleThreadedExecutor in a background '
                     'thread'),
        'openblas_coretype': env_record['env'].get('OPENBLAS_CORETYPE'),
        'exit_codes': codes,
        'ros_domain_id': domain,
        'environment': env_record,
        'statistics': 'median and min-max over repetitions',
        'python_statistics_version': statistics.__name__,
    }


# -- lateness section: command-stream lateness against a bare rclpy timer -------------------
#
# ``python bench/bench_node.py --lateness [--quick] [--clients 0,8,16] [--rates 100]``.  The
# node streams an ExecutePlan goal at 100 Hz and at 1 kHz while a bare rclpy timer publishes
# the same Float64MultiArray at the same rate in the same time window, idle and with 8 query
# client processes calling ~/compute_min_energy back to back.  The bare timer is a plain rclpy node
# in a process of its own (no services, no other callbacks) whose timer callback publishes
# one message, spun by a SingleThreadedExecutor: what rclpy itself gives on this machine at
# that moment; the query clients load the machine for both streams alike.  The lateness of
# command k is its DDS source timestamp minus its due time: the node's planned start (the
# header.stamp of its ~/joint_trajectory, so the node runs with `joints` set) plus k dt, k
# found from the command's value (the plan's rows are distinct; the feedback can drop
# messages at 1 kHz); the timer's start (printed by its process) plus the index of the
# period each tick serves (rcl skips the periods a late timer missed; the tick publishes
# that index).  The node's deadline rule is applied to both streams alike: a step whose
# command did not come, or came later than half a step, is skipped; p50/p99/max are over
# the commands on time, and the skipped steps of both are reported, with the p50 and p99
# over every step (a skipped step counting as later than any sent: infinite once more than
# 1 % are skipped).  The full run repeats every case three times, the cases in turn; the
# ratios are summarized by median and min-max over the repetitions.

#: Target: p99 lateness of the node's stream at most this many times the bare timer's.
TARGET_LATENESS_RATIO = 1.2
LATENESS_RATES = (100.0, 1000.0)
LATENESS_LOAD = 8
BARE_TIMER_TOPIC = '/qeelgs_bench_timer/commands'


def serve_timer(dt, steps):
    """Publish ``steps`` Float64MultiArray commands every ``dt`` s from a bare rclpy timer."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import Float64MultiArray

    from qeelgs_ros.node.conversions import command_msg
    rclpy.init(args=[])
    node = rclpy.create_node(f'qeelgs_bench_timer_{os.getpid()}')
    publisher = node.create_publisher(Float64MultiArray, BARE_TIMER_TOPIC, 10)
    while publisher.get_subscription_count() == 0:
        time.sleep(0.01)
    print('ready', flush=True)
    sys.stdin.readline()
    sent = [0]
    dt_ns = int(round(dt * 1e9))
    start = node.get_clock().now().nanoseconds

    def tick():
        # rcl skips the periods a late timer missed: each tick serves the period just begun,
        # whose index it publishes (the due time of this command is start + index dt).
        index = (node.get_clock().now().nanoseconds - start) // dt_ns
        if index <= steps:
            publisher.publish(command_msg([float(index)]))
        sent[0] = index

    timer = node.create_timer(dt, tick)
    print(json.dumps({'start_ns': start}), flush=True)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        while sent[0] < steps:
            executor.spin_once(timeout_sec=0.1)
    finally:
        node.destroy_timer(timer)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def _lateness_figures(lateness_s, steps, tolerance):
    """
    Figures of one stream under the node's deadline rule, applied alike to both streams.

    A step counts as skipped when no command came for it or its command came
    later than ``tolerance`` (the node skips those; the bare timer sends them
    late); p50/p99/max are over the commands on time.
    """
    import numpy as np
    on_time = [late for late in lateness_s if late <= tolerance]
    figures = _percentiles(on_time) if on_time else {}
    # Every step, a skipped one counting as later than any sent: the percentiles of the
    # stream's per-step lateness, exact while they fall on a step that was sent.
    every = np.array(on_time + [math.inf] * (steps - len(on_time)))
    for name, q in (('p50', 50), ('p99', 99)):
        figures[f'{name}_every_step'] = float(np.percentile(every, q, method='inverted_cdf'))
    figures.update(skipped=steps - len(on_time), sent_late=len(lateness_s) - len(on_time),
                   steps=steps)
    return figures


def _lateness_case(client, dt, horizon, load, env):
    """One stream of the node and one of the bare timer at the same time; their lateness."""
    from qeelgs_interfaces.action import ExecutePlan
    from rclpy.action import ActionClient
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Float64MultiArray
    from trajectory_msgs.msg import JointTrajectory

    from qeelgs_ros.engine import Solver
    from qeelgs_ros.params import load_model

    steps = int(round(horizon / dt))
    plan = Solver(load_model(PARAMS)).plan(p1=0.9, p0=0.7, horizon=horizon, sample_time=dt)
    step_of = {float(row[0]): k for k, row in enumerate(plan.u)}
    qos = QoSProfile(depth=10000, reliability=ReliabilityPolicy.RELIABLE)
    node_stamps, timer_stamps, plans = [], [], []
    subscriptions = [
        client.node.create_subscription(
            Float64MultiArray, f'{NODE}/control_command',
            lambda msg, info: node_stamps.append((msg.data[0], info['source_timestamp'])),
            qos),
        client.node.create_subscription(
            Float64MultiArray, BARE_TIMER_TOPIC,
            lambda msg, info: timer_stamps.append((int(msg.data[0]), info['source_timestamp'])),
            qos),
        client.node.create_subscription(JointTrajectory, f'{NODE}/joint_trajectory',
                                        plans.append, 10)]
    timer = subprocess.Popen([sys.executable, os.path.abspath(__file__), '--bare-timer',
                              repr(dt), str(steps)], stdin=subprocess.PIPE,
                             stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, env=env,
                             cwd=ROOT, text=True)
    loaders = [subprocess.Popen([sys.executable, os.path.abspath(__file__), '--load-client',
                                 f'{NODE}/{SERVICE}', '--duration', repr(horizon + 3.0)],
                                stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                stderr=subprocess.DEVNULL, env=env, cwd=ROOT, text=True)
               for _ in range(load)]
    action = ActionClient(client.node, ExecutePlan, f'{NODE}/execute_plan')
    try:
        if not action.wait_for_server(timeout_sec=TIMEOUT):
            raise TimeoutError('execute_plan is not available')
        for process in [timer] + loaders:
            if process.stdout.readline().strip() != 'ready':
                raise RuntimeError('a helper process did not start')
        time.sleep(0.5)  # let the subscriptions match
        for process in loaders:
            process.stdin.write('go\n')
            process.stdin.flush()
        goal = ExecutePlan.Goal(p1=0.9, p0=0.7, horizon=horizon, sample_time=dt)
        timer.stdin.write('go\n')
        timer.stdin.flush()
        handle = _wait(_wait(client.executor.create_task(action.send_goal_async, goal)))
        timer_start = json.loads(timer.stdout.readline())['start_ns']
        result = _wait(_wait(client.executor.create_task(handle.get_result_async)),
                       horizon + TIMEOUT).result
        timer.wait(horizon + TIMEOUT)
        deadline = time.monotonic() + 3.0
        while (len(node_stamps) < result.steps_published or not plans
               or not any(index >= steps for index, _ in timer_stamps[-1:])) and (
                time.monotonic() < deadline):
            time.sleep(0.01)
    finally:
        client.destroy(action, subscriptions)
        for process in [timer] + loaders:
            if process.poll() is None:
                process.kill()
            process.wait()
    start = plans[-1].header.stamp.sec * 10 ** 9 + plans[-1].header.stamp.nanosec
    dt_ns = int(round(dt * 1e9))
    node_late = [(stamp - start - step_of[value] * dt_ns) * 1e-9
                 for value, stamp in node_stamps if value in step_of]
    # The timer's period 0 begins at its start: its first tick serves period 1 (due at dt).
    timer_late = [(stamp - timer_start - index * dt_ns) * 1e-9
                  for index, stamp in timer_stamps if 1 <= index <= steps]
    assert len(node_late) == result.steps_published, 'a command of the node was not matched'
    node = _lateness_figures(node_late, steps, dt / 2)
    bare = _lateness_figures(timer_late, steps, dt / 2)
    ratio = node['p99'] / bare['p99'] if node.get('p99') and bare.get('p99') else float('nan')
    every = (node['p99_every_step'] / bare['p99_every_step']
             if math.isfinite(bare['p99_every_step']) else float('nan'))
    return {'rate_hz': 1.0 / dt, 'clients': load, 'node_lateness_s': node,
            'bare_timer_lateness_s': bare, 'ratio_p99': ratio, 'ratio_p99_every_step': every}


def _lateness_attempts(client, dt, horizon, load, env, attempts=3):
    """:func:`_lateness_case`, again when the goal's answer is lost (rclpy's ActionClient)."""
    for attempt in range(attempts):
        try:
            return _lateness_case(client, dt, horizon, load, env)
        except TimeoutError:
            if attempt == attempts - 1:
                raise


def _lateness_summary(cases, key):
    """Median, min and max over the repetitions of ``key(case)`` (infinite ones included)."""
    values = [key(case) for case in cases]
    numbers = sorted(value for value in values if not math.isnan(value))
    if not numbers:
        return {'median': float('nan'), 'min': float('nan'), 'max': float('nan'),
                'samples': values}
    return {'median': statistics.median(numbers), 'min': numbers[0], 'max': numbers[-1],
            'samples': values}


def run_lateness(quick=False, loads=(0, LATENESS_LOAD), rates=LATENESS_RATES):
    """
    Run the lateness section; return a JSON-able record.

    Parameters
    ----------
    quick : bool
        One repetition of 0.5 s streams instead of three of 2 s.
    loads : tuple of int
        Numbers of query client processes, one case each per rate.
    rates : tuple of float
        Command rates [Hz].

    Returns
    -------
    dict
        ``cases`` (rate x load, each with its repetitions), ``targets``, ``rows``,
        ``summary``, ``environment``.

    """
    horizon, reps = (0.5, 1) if quick else (2.0, 3)
    runs = {(rate, load): [] for rate in rates for load in loads}
    with _Session('lateness', ['-p', 'joints:=[u]']) as session:
        session.client.service(f'{NODE}/{SERVICE}')
        for _ in range(reps):  # the cases in turn, so that each sees the machine alike
            for rate, load in runs:
                runs[rate, load].append(_lateness_attempts(session.client, 1.0 / rate,
                                                           horizon, load, session.env))
    code, domain = session.exit_codes['node'], session.domain
    rows, targets, cases = [], [], []
    basis = (f'median of {reps} stream(s) of {horizon:g} s of each, at once'
             if reps > 1 else f'one stream of {horizon:g} s of each, at once')
    for (rate, load), repetitions in runs.items():
        case = {'rate_hz': rate, 'clients': load, 'repetitions': repetitions,
                'ratio_p99': _lateness_summary(repetitions, lambda c: c['ratio_p99']),
                'ratio_p99_every_step': _lateness_summary(
                    repetitions, lambda c: c['ratio_p99_every_step'])}
        cases.append(case)
        label = f'{rate:g} Hz, {load} query clients'
        for source in ('node', 'bare_timer'):
            def median(name, scale=1e3):
                return _lateness_summary(repetitions, lambda c: c[f'{source}_lateness_s'].get(
                    name, float('nan')) * scale)['median']
            rows.append({'measure': f'{label}, {source.replace("_", " ")}',
                         'p50_ms': median('p50'), 'p99_ms': median('p99'),
                         'max_ms': median('max'), 'p99_every_step_ms': median('p99_every_step'),
                         'skipped': median('skipped', 1), 'sent_late': median('sent_late', 1),
                         'steps': repetitions[0]['node_lateness_s']['steps']})
        targets.append(common.target(
            f'lateness_p99_ratio_{rate:g}hz_{load}clients',
            f'p99 command lateness, node / bare rclpy timer ({label})',
            case['ratio_p99']['median'], TARGET_LATENESS_RATIO, 'ratio', basis=basis))
    summary = '; '.join(
        f"{c['rate_hz']:g} Hz, {c['clients']} clients: p99 ratio "
        f"{c['ratio_p99']['median']:.2f} ({c['ratio_p99']['min']:.2f}-"
        f"{c['ratio_p99']['max']:.2f}), skipped node "
        f"{'/'.join(str(r['node_lateness_s']['skipped']) for r in c['repetitions'])} vs timer "
        f"{'/'.join(str(r['bare_timer_lateness_s']['skipped']) for r in c['repetitions'])} of "
        f"{c['repetitions'][0]['node_lateness_s']['steps']}" for c in cases)
    summary += f' (target <= {TARGET_LATENESS_RATIO}; {basis})'
    return {'summary': summary, 'targets': targets, 'rows': rows, 'cases': cases,
            'horizon_s': horizon, 'repetitions': reps, 'exit_code': code,
            'ros_domain_id': domain, 'environment': common.environment()}


def main(argv=None):
    """Command line: the benchmark, or one of its helper processes."""
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ['--bare-server']:
        return serve_bare()
    if argv[:1] == ['--load-client']:
        return load_client(argv[1], float(argv[argv.index('--duration') + 1]))
    if argv[:1] == ['--bare-timer']:
        return serve_timer(float(argv[1]), int(argv[2]))
    quick = '--quick' in argv
    if '--lateness' in argv:
        loads = (0, LATENESS_LOAD)
        rates = LATENESS_RATES
        if '--clients' in argv:
            loads = tuple(int(n) for n in argv[argv.index('--clients') + 1].split(','))
        if '--rates' in argv:
            rates = tuple(float(n) for n in argv[argv.index('--rates') + 1].split(','))
        record = run_lateness(quick=quick, loads=loads, rates=rates)
    else:
        record = run(quick=quick)
    print(record['summary'])
    for row in record['rows']:
        print('  ' + ', '.join(f'{k} {v:.4g}' if isinstance(v, float) else f'{k} {v}'
                               for k, v in row.items()))
    coretype = record.get('openblas_coretype')
    print(f'OPENBLAS_CORETYPE={coretype}' if coretype else 'OPENBLAS_CORETYPE not set')
    return 0


if __name__ == '__main__':
    sys.exit(main())
