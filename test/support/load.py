"""
Load the node with concurrent clients while a plan streams and the model is switched.

The client loop, the command stream check and the model switcher of the load
tests, and their long run (:func:`run`, the ``slow`` test of
``test/robustness/test_load.py``)::

    python tools/load_test.py                             # 8 clients x 1,000 requests
    python tools/load_test.py --clients 4 --requests 200  # smaller

The run starts ``qeelgs_node`` on ``config/drone_altitude.yaml`` (model A;
DDS discovery on loopback, its own ``ROS_DOMAIN_ID``) and then, all at once:

* **clients**: ``--clients`` worker processes (each its own ROS context and
  node, spinning in a background thread) send ``--requests`` requests each,
  one at a time (``call_async`` and a bounded wait), drawn from a pool of
  mixed requests to the four services: answers of every kind, and refusals;
* **command stream**: an ExecutePlan goal planned on model A streams one
  ``~/control_command`` per step at 1 / ``--dt`` Hz (100 Hz) for the whole run;
  this process counts the messages and their receive times, and the goal's
  feedback (step index and ``time_from_start``);
* **parameter changes**: this process switches the model between A and B
  (``~/set_parameters_atomically``, every ``--switch-period`` s); B differs
  from A in Sigma (the plant: new Gramians), x0, the event's w and threshold.
  Every few switches it also sends an invalid update, which must be refused.

Checks:

* every client request is answered within ``--timeout`` (else it is *lost*),
  and the answer equals the engine's answer on model A or on model B exactly
  (bit for bit or within a relative 1e-12, every field, the same refusal
  field), else it is *mismatched*: an answer mixing the two models matches
  neither.  Requests whose answers on A and B are the same are counted apart;
* right after each accepted switch the model that was set is the one serving
  (the switcher is the only writer), after each refusal the previous one;
* the command stream: the i-th message received equals row i of the engine's
  plan on model A, and as many messages arrive as the goal reports published
  (no gap, no duplicate, no reordering); the feedback steps are 0, 1, 2, ...

Latency (per request, at the client) and the receive-time gaps of the stream
are measured and printed, not checked.  The exit status is 1 when a request
was lost or mismatched, the stream has a gap or a wrong row, a switch was not
served as set, or the node crashed or logged a traceback or an internal
error; else 0.

``python -m support.load --worker`` (from ``test/``) is one client process of
the run.
"""

from collections import Counter
import json
import math
import os
import random
import subprocess
import sys
import threading
import time

from support import fuzz
from support.isolation import ros_env
from support.paths import ROOT

#: Model B: model A (the drone file) with these parameters changed.
B_CHANGES = {
    'system.Sigma': [0.36, 0.0, 0.0, 0.16],
    'initial_state.x0': [0.1, -0.2],
    'event.w': [1.0, 0.25],
    'event.threshold': 0.05,
}
#: History depth of the clients' service QoS.  Each client's reader also receives the
#: answers to the other clients (rmw_fastrtps_cpp); with the ROS default of 10 a
#: client that is not scheduled for a while loses its own answer among them.
DEFAULT_CLIENT_DEPTH = 100
#: An invalid update (Sigma not positive definite), sent every few switches.
INVALID_UPDATE = {'system.Sigma': [0.25, 0.0, 0.0, -0.25]}


def models():
    """Return the flat parameters and the models of A (the drone file) and B."""
    from support.ros_harness import DRONE
    from qeelgs_ros.params import load_parameter_file, model_from_parameters
    a = dict(load_parameter_file(DRONE))
    b = dict(a, **B_CHANGES)
    return a, b, model_from_parameters(a), model_from_parameters(b)


def request_pool():
    """Return the mixed requests the clients draw from (answers and refusals, four services)."""
    Case = fuzz.Case
    pool = []
    for p1 in (0.6, 0.75, 0.9, 0.99, 1e-6):
        pool.append(Case('energy', {'p1': p1}))
    pool += [Case('energy', {'q1': 1e-9}), Case('energy', {'p1': 0.9, 'p0': 0.7}),
             Case('energy', {'p1': 0.9, 'w': [1.0, 1.0]}),
             Case('energy', {'p1': 0.8, 'horizon': 2.0}),
             Case('snr', {}), Case('snr', {'w': [0.0, 1.0]}), Case('snr', {'horizon': 3.0}),
             Case('probability', {'energy': 1.0}), Case('probability', {'energy': 0.25}),
             Case('probability', {'energy': 2.0, 'q0': 0.2}),
             Case('probability', {'energy': 1e3, 'horizon': 0.5}),
             Case('plan', {'p1': 0.9}), Case('plan', {'p1': 0.8, 'mode': 'discrete'}),
             Case('plan', {'q1': 1e-6, 'horizon': 0.5, 'sample_time': 0.05}),
             Case('plan', {'p1': 0.7, 'horizon': 2.0})]
    # Refusals: the same on both models.
    pool += [Case('energy', {'p1': 1.5}), Case('snr', {'w': [1.0, 2.0, 3.0]}),
             Case('plan', {'p1': 0.9, 'mode': 'bang-bang'}),
             Case('probability', {'energy': -1.0})]
    return pool


# -- one client ----------------------------------------------------------------------------

def client_loop(ros_client, index, requests, seed, oracles, timeout, max_seconds,
                depth=None):
    """
    Send ``requests`` requests from the pool, one at a time; return the client's summary.

    Each answer must equal the engine's on model A or on model B.
    """
    rng = random.Random(seed * 1000 + index)
    pool = request_pool()
    expected = [[oracle.expect(case) for oracle in oracles] for case in pool]
    counts = Counter()
    latencies, failures = [], []
    deadline = time.monotonic() + max_seconds
    for _ in range(requests):
        if time.monotonic() > deadline:
            counts['not sent (time limit)'] += 1
            continue
        position = rng.randrange(len(pool))
        case = pool[position]
        srv_type = fuzz.request_type(case.service)
        response, seconds = fuzz.call(ros_client, srv_type, fuzz.SERVICES[case.service],
                                      fuzz.build_request(case), timeout, depth)
        counts['sent'] += 1
        if response is None:
            counts['lost'] += 1
            failures.append(f'lost: {case.describe()}')
            continue
        latencies.append(seconds)
        verdicts = [fuzz.judge(case, response, expectation)
                    for expectation in expected[position]]
        matches = ''.join(name for name, verdict in zip('AB', verdicts) if verdict.ok)
        if not matches:
            counts['mismatched'] += 1
            failures.append(f'mismatched: {case.describe()}: A: {verdicts[0].detail}; '
                            f'B: {verdicts[1].detail}')
        else:
            counts[{'A': 'model A', 'B': 'model B', 'AB': 'same on A and B'}[matches]] += 1
    return {'index': index, 'counts': dict(counts), 'latencies': latencies,
            'failures': failures[:10]}


def worker_main(args):
    """One client process: wait for 'go' on stdin, run the loop, print the summary as JSON."""
    import rclpy
    from support.ros_harness import RosClient
    _, _, model_a, model_b = models()
    oracles = [fuzz.Oracle(model_a), fuzz.Oracle(model_b)]
    rclpy.init(args=[])
    try:
        with RosClient(f'load_client_{args.index}') as client:
            if not fuzz.wait_services(client, args.timeout):
                print(json.dumps({'index': args.index, 'error': 'services not found'}))
                return 1
            for service, name in fuzz.SERVICES.items():  # match the clients of this QoS too
                deep = fuzz.service_client(client, fuzz.request_type(service), name,
                                           args.client_depth or None)
                deep.wait_for_service(args.timeout)
            print('ready', flush=True)
            if sys.stdin.readline().strip() != 'go':
                return 1
            summary = client_loop(client, args.index, args.requests, args.seed, oracles,
                                  args.timeout, args.max_seconds, args.client_depth or None)
    finally:
        rclpy.try_shutdown()
    print(json.dumps(summary), flush=True)
    return 0


class ProcessClients:
    """``count`` client processes (``python -m support.load --worker``), released by :meth:`go`."""

    def __init__(self, count, requests, seed, timeout, max_seconds, depth=None):
        extra = ['--client-depth', str(depth or 0)]
        self.processes = [
            subprocess.Popen([sys.executable, '-m', 'support.load', '--worker',
                              '--index', str(index),
                              '--requests', str(requests), '--seed', str(seed),
                              '--timeout', str(timeout), '--max-seconds', str(max_seconds)]
                             + extra,
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                             env=ros_env(), cwd=os.path.join(ROOT, 'test'))
            for index in range(count)]

    def ready(self, timeout):
        """Wait for every process's 'ready' line; return whether all came in time."""
        results = [None] * len(self.processes)

        def read(position, process):
            results[position] = process.stdout.readline().strip()
        threads = [threading.Thread(target=read, args=item, daemon=True)
                   for item in enumerate(self.processes)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join(timeout)
        return all(result == 'ready' for result in results)

    def go(self):
        for process in self.processes:
            process.stdin.write('go\n')
            process.stdin.flush()

    def results(self, timeout):
        """Wait for the processes; return their summaries (a dict with 'error' when none)."""
        out = []
        for index, process in enumerate(self.processes):
            try:
                stdout, _ = process.communicate(timeout=timeout)
            except subprocess.TimeoutExpired:
                process.kill()
                stdout, _ = process.communicate()
            lines = [line for line in stdout.splitlines() if line.startswith('{')]
            out.append(json.loads(lines[-1]) if lines else
                       {'index': index, 'error': f'no summary (exit {process.returncode})'})
        return out

    def kill(self):
        for process in self.processes:
            if process.poll() is None:
                process.kill()
                process.wait()


class ThreadClients:
    """The same clients as threads of this process (each its own node and executor thread)."""

    def __init__(self, count, requests, seed, timeout, max_seconds, oracles, depth=None):
        from support.ros_harness import RosClient
        self.clients = [RosClient(f'load_client_{index}') for index in range(count)]
        self._go = threading.Event()
        self._results = [None] * count
        self._threads = []
        for index, client in enumerate(self.clients):
            def body(index=index, client=client):
                self._go.wait()
                self._results[index] = client_loop(client, index, requests, seed, oracles,
                                                   timeout, max_seconds, depth)
            self._threads.append(threading.Thread(target=body, daemon=True))
        self._timeout = timeout
        self._depth = depth

    def ready(self, timeout):
        ok = all(fuzz.wait_services(client, timeout) for client in self.clients)
        for client in self.clients:
            for service, name in fuzz.SERVICES.items():
                ok &= fuzz.service_client(client, fuzz.request_type(service), name,
                                          self._depth).wait_for_service(timeout)
        for thread in self._threads:
            thread.start()
        return ok

    def go(self):
        self._go.set()

    def results(self, timeout):
        for thread in self._threads:
            thread.join(timeout)
        return [result if result is not None else {'index': index, 'error': 'not finished'}
                for index, result in enumerate(self._results)]

    def kill(self):
        self._go.set()
        for client in self.clients:
            client.close()


# -- the switcher ------------------------------------------------------------------------

class Switcher(threading.Thread):
    """
    Switch the node between two models until stopped; check each switch is served as set.

    After an accepted switch the probes (energy and snr) must equal the engine's
    answers on the model just set; after a refused invalid update, on the model
    before it.  Bounded by ``max_switches``.
    """

    def __init__(self, ros_client, params, oracles, period, timeout, max_switches=100_000,
                 invalid_every=5, depth=None):
        super().__init__(daemon=True)
        self.depth = depth
        self.client = ros_client
        self.params = params
        self.oracles = oracles
        self.period = period
        self.timeout = timeout
        self.max_switches = max_switches
        self.invalid_every = invalid_every
        self.stop_event = threading.Event()
        self.counts = Counter()
        self.failures = []
        self.current = 0
        self.probes = [fuzz.Case('energy', {'p1': 0.9}), fuzz.Case('snr', {})]

    def set_atomically(self, values):
        from rcl_interfaces.srv import SetParametersAtomically
        request = SetParametersAtomically.Request(
            parameters=self.client.parameter_msgs(values))
        response, _ = fuzz.call(self.client, SetParametersAtomically,
                                'set_parameters_atomically', request, self.timeout)
        return None if response is None else response.result

    def verify(self, which):
        for case in self.probes:
            self.counts['probes sent'] += 1
            response, _ = fuzz.call(self.client, fuzz.request_type(case.service),
                                    fuzz.SERVICES[case.service], fuzz.build_request(case),
                                    self.timeout, self.depth)
            if response is None:
                self.counts['probe lost'] += 1
                self.failures.append(f'probe lost after switching to {"AB"[which]}')
                return
            verdict = fuzz.judge(case, response, self.oracles[which].expect(case))
            if not verdict.ok:
                self.counts['probe wrong'] += 1
                self.failures.append(f'after switching to {"AB"[which]}: {case.describe()}: '
                                     f'{verdict.detail}')

    def run(self):
        count = 0
        while not self.stop_event.is_set() and count < self.max_switches:
            count += 1
            if self.invalid_every and count % self.invalid_every == 0:
                result = self.set_atomically(INVALID_UPDATE)
                if result is None:
                    self.counts['update lost'] += 1
                elif result.successful or not result.reason.startswith('system.Sigma: '):
                    self.counts['invalid accepted'] += 1
                    self.failures.append(f'invalid update: {result.successful} {result.reason}')
                else:
                    self.counts['invalid refused'] += 1
                self.verify(self.current)
            else:
                target = 1 - self.current
                result = self.set_atomically(self.params[target])
                if result is None:
                    self.counts['update lost'] += 1
                    self.failures.append('switch lost')
                    break
                if not result.successful:
                    self.counts['switch refused'] += 1
                    self.failures.append(f'switch refused: {result.reason}')
                    break
                self.current = target
                self.counts['switches'] += 1
                self.verify(target)
            self.stop_event.wait(self.period)


# -- the command stream --------------------------------------------------------------------

class Stream:
    """Receive times and rows of ``~/control_command``; feedback of the goal."""

    def __init__(self, ros_client, depth=None):
        from support.ros_harness import Collector, SafeActionClient
        from qeelgs_interfaces.action import ExecutePlan
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from std_msgs.msg import Float64MultiArray
        self.client = ros_client
        self.commands = []
        self.feedback = Collector()
        self._lock = threading.Lock()
        self.subscription = ros_client.node.create_subscription(
            Float64MultiArray, '/qeelgs/control_command', self._on_command,
            QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
        if depth is None:
            self.action = SafeActionClient(ros_client.node, ExecutePlan, '/qeelgs/execute_plan')
        else:
            self.action = SafeActionClient(
                ros_client.node, ExecutePlan, '/qeelgs/execute_plan',
                feedback_sub_qos_profile=QoSProfile(depth=max(depth, 1000),
                                                    reliability=ReliabilityPolicy.RELIABLE))

    def send_goal(self, goal, timeout):
        """Send the goal (feedback to this stream); return the accepted goal handle."""
        from support.ros_harness import wait_future
        if not self.action.wait_for_server(timeout_sec=timeout):
            raise RuntimeError('the ExecutePlan server did not come up')
        handle = wait_future(self.action.send_goal_async(goal, feedback_callback=self.on_feedback),
                             timeout)
        if not handle.accepted:
            raise RuntimeError('goal rejected')
        return handle

    def close(self):
        self.client.node.destroy_subscription(self.subscription)
        self.action.destroy()

    def _on_command(self, msg):
        with self._lock:
            self.commands.append((time.monotonic(), list(msg.data)))

    def on_feedback(self, msg):
        self.feedback((time.monotonic(), msg.feedback.step, msg.feedback.time_from_start))

    def snapshot(self):
        with self._lock:
            return list(self.commands)

    def wait_matched(self, timeout):
        deadline = time.monotonic() + timeout
        while self.subscription.get_publisher_count() < 1:
            if time.monotonic() > deadline:
                return False
            time.sleep(0.01)
        return True


class Diagnostics:
    """The node's ``requests_served`` counter from /diagnostics, with receive times."""

    def __init__(self, ros_client):
        from diagnostic_msgs.msg import DiagnosticArray
        self._lock = threading.Lock()
        self.values = []
        self.subscription = ros_client.node.create_subscription(
            DiagnosticArray, '/diagnostics', self._on_message, 10)

    def _on_message(self, msg):
        for status in msg.status:
            if status.name == '/qeelgs: model':
                values = {kv.key: kv.value for kv in status.values}
                with self._lock:
                    self.values.append((time.monotonic(), int(values['requests_served'])))

    def served_after(self, moment, timeout):
        """Return the first ``requests_served`` received after ``moment`` (None if none)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self._lock:
                later = [value for stamp, value in self.values if stamp > moment]
            if later:
                return later[0]
            time.sleep(0.05)
        return None


def analyze_stream(commands, feedback, plan, published, dt, final=0):
    """
    Return the stream's figures: counts, gaps in the indices, wrong rows, receive-time gaps.

    ``commands`` are (receive time, row) in arrival order: the ``published`` plan
    rows, in the order of their steps (the steps of ``feedback``; late steps are
    skipped, never sent), then ``final`` final commands (the end-of-plan command).
    """
    import numpy as np
    rows = np.asarray(plan.u, dtype=float)
    steps = [step for _, step, _ in feedback]
    step_of = sorted(steps) if len(steps) == published else list(range(published))
    wrong_rows = []
    for position, (_, row) in enumerate(commands):
        if position >= published:
            if position >= published + final:
                wrong_rows.append(position)
            continue
        want = rows[step_of[position]] if step_of[position] < len(rows) else None
        if want is None or not all(fuzz.same_number(a, b)[0]
                                   for a, b in zip(row, want.tolist())):
            wrong_rows.append(position)
    received = len(commands)
    commands = commands[:published]
    times = [t for t, _ in commands]
    gaps = [b - a for a, b in zip(times, times[1:])]
    lateness = ([t - (times[0] + (k - step_of[0]) * dt) for k, t in zip(step_of, times)]
                if times else [])
    missing_feedback = published - len(set(steps))
    return {
        'published': published,
        'received': received,
        'missing': published + final - received,
        'wrong_rows': len(wrong_rows),
        'first_wrong_row': wrong_rows[0] if wrong_rows else None,
        'feedback_received': len(steps),
        'feedback_missing': missing_feedback,
        'feedback_in_order': steps == sorted(steps) and len(set(steps)) == len(steps),
        'feedback_times_exact': all(abs(t - k * dt) <= 1e-12 * max(1.0, k * dt)
                                    for _, k, t in feedback),
        'gap_p50': fuzz.percentile(gaps, 50),
        'gap_p99': fuzz.percentile(gaps, 99),
        'gap_max': max(gaps) if gaps else math.nan,
        'gaps_over_2dt': sum(gap > 2 * dt for gap in gaps),
        'gaps_over_5dt': sum(gap > 5 * dt for gap in gaps),
        'catch_up': sum(gap < dt / 4 for gap in gaps),
        'lateness_max': max(lateness) if lateness else math.nan,
        'duration': times[-1] - times[0] if len(times) > 1 else 0.0,
    }


# -- the run -------------------------------------------------------------------------------

def run_load(ros_client, clients, requests, seed, dt, stream_seconds, switch_period,
             timeout, max_seconds, processes=True, depth=None):
    """
    Run the load against a running node (model A loaded); return the results dict.

    ``ros_client`` is this process's client (stream, feedback, switcher).
    """
    from action_msgs.msg import GoalStatus
    from support.ros_harness import wait_future
    from qeelgs_interfaces.action import ExecutePlan
    params_a, params_b, model_a, model_b = models()
    oracles = [fuzz.Oracle(model_a), fuzz.Oracle(model_b)]
    expectations = [[oracle.expect(case) for oracle in oracles] for case in request_pool()]
    distinct = sum(1 for a, b in expectations if a.result is not None and b.result is not None
                   and results_differ(a.result, b.result))
    goal = ExecutePlan.Goal(p1=0.9, horizon=stream_seconds, sample_time=dt)
    plan = oracles[0].solver.plan(p1=0.9, horizon=stream_seconds, sample_time=dt)
    if processes:
        workers = ProcessClients(clients, requests, seed, timeout, max_seconds, depth)
    else:
        workers = ThreadClients(clients, requests, seed, timeout, max_seconds, oracles, depth)
    stream = Stream(ros_client, depth)
    diagnostics = Diagnostics(ros_client)
    switcher = Switcher(ros_client, [params_a, params_b], oracles, switch_period, timeout,
                        depth=depth)
    for case in switcher.probes:
        fuzz.service_client(ros_client, fuzz.request_type(case.service),
                            fuzz.SERVICES[case.service], depth).wait_for_service(timeout)
    results = {'clients': [], 'switcher': switcher, 'distinct_requests': distinct,
               'pool': len(request_pool())}
    try:
        if not workers.ready(max(60.0, timeout)):
            raise RuntimeError('the clients did not come up')
        if not stream.wait_matched(timeout):
            raise RuntimeError('the command stream did not match')
        handle = stream.send_goal(goal, timeout)
        if not stream.feedback.wait_count(1, timeout):
            raise RuntimeError('no feedback from the goal')
        switcher.start()
        start = time.monotonic()
        workers.go()
        results['clients'] = workers.results(max_seconds + 2 * timeout)
        results['load_seconds'] = time.monotonic() - start
        switcher.stop_event.set()
        switcher.join(2 * timeout)
        stream_running = not handle.get_result_async().done()
        cancel = wait_future(handle.cancel_goal_async(), timeout)
        outcome = wait_future(handle.get_result_async(), timeout)
        results['stream_covered_load'] = stream_running
        results['goal_status'] = outcome.status
        results['goal_canceled'] = (outcome.status == GoalStatus.STATUS_CANCELED
                                    and len(cancel.goals_canceling) == 1)
        published = outcome.result.steps_published
        final = 1 if outcome.result.final_command else 0
        deadline = time.monotonic() + timeout
        while len(stream.snapshot()) < published + final and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.2)  # nothing more may come
        stream.feedback.wait_count(published, 1.0)
        results['stream'] = analyze_stream(stream.snapshot(), stream.feedback.snapshot(), plan,
                                           published, dt, final)
        # Back to A: the node ends on the file's model.
        if switcher.current != 0:
            switcher.set_atomically(params_a)
            switcher.current = 0
        switcher.verify(0)
        results['node_served'] = diagnostics.served_after(time.monotonic(), timeout)
    finally:
        switcher.stop_event.set()
        workers.kill()
        stream.close()
        ros_client.node.destroy_subscription(diagnostics.subscription)
    return results


def results_differ(first, second):
    """Whether two engine results differ in any field (arrays element-wise, NaN equal NaN)."""
    import dataclasses
    import numpy as np
    for item in dataclasses.fields(first):
        a, b = getattr(first, item.name), getattr(second, item.name)
        if isinstance(a, (np.ndarray, list, tuple)):
            if not np.array_equal(np.asarray(a, float), np.asarray(b, float), equal_nan=True):
                return True
        elif a != b and not (isinstance(a, float) and math.isnan(a) and math.isnan(b)):
            return True
    return False


def summarize(results):
    """Merge the clients' summaries; return (counts, latencies, failures)."""
    counts, latencies, failures = Counter(), [], []
    for summary in results['clients']:
        if 'error' in summary:
            counts['client errors'] += 1
            failures.append(f'client {summary["index"]}: {summary["error"]}')
            continue
        counts.update(summary['counts'])
        latencies += summary['latencies']
        failures += summary['failures']
    return counts, latencies, failures


def report(args, domain, results, crashed, alarms, code, elapsed):
    """Return the printed summary of a run."""
    counts, latencies, failures = summarize(results)
    switcher = results['switcher']
    stream = results.get('stream', {})
    total = args.clients * args.requests
    lines = [f'load_test: {args.clients} clients x {args.requests} requests, seed {args.seed}, '
             f'ROS_DOMAIN_ID {domain}, {"processes" if not args.threads else "threads"}, client '
             f'QoS {"keep last %d" % args.client_depth if args.client_depth else "ROS default"}, '
             f'{elapsed:.1f} s wall ({results.get("load_seconds", math.nan):.1f} s of load)']
    lines.append(f'  requests: {counts["sent"]} of {total} sent, answered '
                 f'{counts["sent"] - counts["lost"]}, lost {counts["lost"]}, '
                 f'mismatched {counts["mismatched"]}, client errors {counts["client errors"]}')
    lines.append(f'    equal to model A {counts["model A"]}, to model B {counts["model B"]}, '
                 f'same on both {counts["same on A and B"]} (pool of {results["pool"]} '
                 f'requests, {results["distinct_requests"]} with different answers on A and B)')
    lines.append(f'    latency under load: p50 {1e3 * fuzz.percentile(latencies, 50):.2f} ms, '
                 f'p99 {1e3 * fuzz.percentile(latencies, 99):.2f} ms, max '
                 f'{1e3 * max(latencies or [math.nan]):.1f} ms; throughput '
                 f'{len(latencies) / results.get("load_seconds", math.nan):.0f} answers/s')
    sc = switcher.counts
    sent = counts['sent'] + sc['probes sent']
    lines.append(f'    service requests sent by all clients and probes: {sent}; the node counted '
                 f'{results.get("node_served")} served (/diagnostics requests_served)')
    lines.append(f'  parameter changes: {sc["switches"]} switches A<->B, '
                 f'{sc["invalid refused"]} invalid updates refused, '
                 f'{sc["invalid accepted"]} accepted; probes after each: wrong '
                 f'{sc["probe wrong"]}, lost {sc["probe lost"] + sc["update lost"]}')
    if stream:
        lines.append(f'  command stream at {1 / args.dt:.0f} Hz: {stream["published"]} published, '
                     f'{stream["received"]} received, {stream["missing"]} missing, '
                     f'{stream["wrong_rows"]} rows differing from the plan; covered the whole '
                     f'load: {results["stream_covered_load"]}; canceled at the end: '
                     f'{results["goal_canceled"]}')
        lines.append(f'    feedback: {stream["feedback_received"]} received, '
                     f'{stream["feedback_missing"]} step indices missing, in order: '
                     f'{stream["feedback_in_order"]}, time_from_start = k dt: '
                     f'{stream["feedback_times_exact"]}')
        lines.append(f'    receive-time gaps: p50 {1e3 * stream["gap_p50"]:.1f} ms, p99 '
                     f'{1e3 * stream["gap_p99"]:.1f} ms, max {1e3 * stream["gap_max"]:.1f} ms; '
                     f'{stream["gaps_over_2dt"]} over 2 dt, {stream["gaps_over_5dt"]} over 5 dt, '
                     f'{stream["catch_up"]} under dt/4 (sent late, in a burst); '
                     f'largest lateness against t0 + k dt {1e3 * stream["lateness_max"]:.1f} ms')
    lines.append(f'  node crashed: {crashed}; exit code after SIGINT: {code}; log lines with '
                 f'{"/".join(fuzz.LOG_ALARMS)}: {len(alarms)}')
    for text in (failures + switcher.failures)[:20]:
        lines.append(f'    {text[:400]}')
    for line in alarms[:10]:
        lines.append(f'    log: {line[:300]}')
    return '\n'.join(lines)


def failed(results, crashed, alarms, code):
    """Return True when anything was lost, mismatched, missing or wrong."""
    counts, _, _ = summarize(results)
    stream = results.get('stream')
    sc = results['switcher'].counts
    return bool(
        counts['lost'] or counts['mismatched'] or counts['client errors']
        or counts['not sent (time limit)'] or sc['probe wrong'] or sc['probe lost']
        or sc['update lost'] or sc['invalid accepted'] or sc['switch refused']
        or not stream or stream['missing'] or stream['wrong_rows']
        or stream['feedback_missing'] or not stream['feedback_in_order']
        or not results.get('goal_canceled') or crashed or alarms or code)


def run(args):
    """Start the node, run the load, print the summary; return the exit status (rclpy is up)."""
    domain = os.environ['ROS_DOMAIN_ID']
    from support.ros_harness import DRONE, NodeProcess, RosClient
    node = NodeProcess(DRONE)
    start = time.monotonic()
    results, code, crashed = None, None, False
    try:
        with RosClient('load_test_monitor') as client:
            if not fuzz.wait_services(client, args.timeout):
                print('the node did not come up:\n' + node.stderr(), file=sys.stderr)
                return 1
            results = run_load(client, args.clients, args.requests, args.seed, args.dt,
                               args.stream_seconds, args.switch_period, args.timeout,
                               args.max_seconds, processes=not args.threads,
                               depth=args.client_depth or None)
            crashed = not node.alive
    finally:
        code = node.stop() if node.alive else node.process.returncode
        alarms = fuzz.log_alarms(node.stderr())
        node.cleanup()
    print(report(args, domain, results, crashed, alarms, code, time.monotonic() - start))
    return 1 if failed(results, crashed, alarms, code) else 0


def parser():
    """Return the parser of the long run's options (and of one ``--worker`` client)."""
    return fuzz.run_parser(__doc__, 900.0, 'clients stop sending', (
        ('--clients', int, 8, 'client processes'),
        ('--requests', int, 1000, 'requests per client'),
        ('--dt', float, 0.01, 'sample time of the streamed plan [s]'),
        ('--stream-seconds', float, 600.0,
         'horizon of the streamed plan [s]; it is canceled when the load ends'),
        ('--switch-period', float, 0.05, 'pause between two parameter updates [s]'),
        ('--threads', None, None, 'run the clients as threads of this process, not processes'),
        ('--client-depth', int, DEFAULT_CLIENT_DEPTH, "history depth (keep last) of the clients' "
         'service QoS and of the feedback reader (0: the ROS defaults, keep last 10)'),
        ('--worker', None, None, None),
        ('--index', int, 0, None)))


if __name__ == '__main__':
    sys.exit(worker_main(parser().parse_args()))
