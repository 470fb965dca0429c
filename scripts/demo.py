#!/usr/bin/env python3
"""
Demo of the qeelgs node (``make demo``).

Starts ``qeelgs_node`` on ``config/drone_altitude.yaml`` in a subprocess,
asks every service the paper's drone question (p0 = 0.7 -> p1 = 0.9), runs an
ExecutePlan goal while collecting the ZOH commands, runs a small Monte Carlo
validation, then closes the loop: ``qeelgs_plant`` simulates the drone on the
node's topics and one ``ExecutePlan(mode='feedback')`` goal (p1 = 0.9 from the
plant's state) runs the feedback policy on the plant's states; the demo prints
the energy the plant used and whether the event occurred.  Every number is
compared with the engine run offline in this process (each feedback command
with the policy applied to the state the node reports).  Then the node is
stopped with SIGINT.

DDS discovery stays on the loopback interface
(``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``) and the demo runs on a private
ROS domain: the first of ``QEELGS_DEMO_DOMAIN_ID`` (one domain or a
comma-separated list) that is free, else of a few derived from its process
id (never the inherited ``ROS_DOMAIN_ID``, where ``make run`` may serve).
Before starting its node it listens for another qeelgs node on a candidate
domain and skips the domain when it finds one; when every candidate is taken
it refuses with a message.  So two demos, or a demo beside ``make run``,
never talk to each other's node.  Exit code 0 when
the node answered and online and offline agree, 1 otherwise.
"""

import contextlib
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PARAMS = os.path.join(ROOT, 'config', 'drone_altitude.yaml')
TIMEOUT = 30.0
#: Seed of the simulated plant's noise.
PLANT_SEED = 1
#: The node's state_timeout in the demo [s] (five steps: a loaded machine may delay the plant).
STATE_TIMEOUT = 0.5
#: Variable that fixes the demo's domain.
DOMAIN_VARIABLE = 'QEELGS_DEMO_DOMAIN_ID'
#: How long [s] the demo listens for another qeelgs node before starting its own.
PROBE_TIME = 5.0
#: Domains tried when none is given.
CANDIDATES = 5

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.pop('ROS_STATIC_PEERS', None)
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)


def start(executable, module, options, log):
    """Start ``executable`` (or ``python -m module``) on PARAMS with ``-p`` ``options``."""
    script = shutil.which(executable)
    command = [script] if script else [sys.executable, '-m', module]
    command += ['--ros-args', '--params-file', PARAMS]
    for name, value in options:
        command += ['-p', f'{name}:={value}']
    return subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT,
                            stdin=subprocess.DEVNULL, env=dict(os.environ), cwd=ROOT)


def start_node(log):
    """Start the node subprocess; its output goes to ``log``."""
    return start('qeelgs_node', 'qeelgs_ros.node', [('state_timeout', STATE_TIMEOUT)], log)


def start_plant(log):
    """Start ``qeelgs_plant`` on the node's parameter file; its output goes to ``log``."""
    return start('qeelgs_plant', 'qeelgs_ros.node.plant_main', [('plant.seed', PLANT_SEED)], log)


def stop(process, timeout=20):
    """Stop a subprocess with SIGINT (killed after ``timeout`` s); return its exit code."""
    if process.poll() is None:
        process.send_signal(signal.SIGINT)
    with contextlib.suppress(subprocess.TimeoutExpired):
        return process.wait(timeout)
    process.kill()
    return process.wait()


def candidate_domains():
    """Return the domains to try: the given ones (``7`` or ``7,8,9``) or a few from the pid."""
    given = os.environ.get(DOMAIN_VARIABLE)
    if given:
        return [int(item) for item in given.split(',') if item.strip()]
    first = os.getpid() % 101
    return [1 + (first + 17 * k) % 101 for k in range(CANDIDATES)]


def other_qeelgs_nodes(node):
    """Return the qeelgs nodes ``node`` discovers within :data:`PROBE_TIME` seconds."""
    deadline = time.monotonic() + PROBE_TIME
    found = []
    while time.monotonic() < deadline and not found:
        found = [f'{namespace.rstrip("/")}/{name}'
                 for name, namespace in node.get_node_names_and_namespaces()
                 if name == 'qeelgs' or name.startswith('_qeelgs')]
        time.sleep(0.1)
    return found


def private_domain(rclpy):
    """
    Initialize rclpy on a domain without another qeelgs node; return it (None: refused).

    A candidate domain with a qeelgs node is skipped for the next; when none
    is left the demo refuses with a message.
    """
    from rclpy.signals import SignalHandlerOptions
    for domain in candidate_domains():
        rclpy.init(args=[], domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
        probe = rclpy.create_node('qeelgs_demo_probe')
        found = other_qeelgs_nodes(probe)
        probe.destroy_node()
        if not found:
            os.environ['ROS_DOMAIN_ID'] = str(domain)
            return domain
        rclpy.try_shutdown()
        print(f'qeelgs demo: ROS_DOMAIN_ID={domain} already has a qeelgs node '
              f'({", ".join(found)})', file=sys.stderr)
    print('qeelgs demo: error: no private ROS domain: every domain tried has a qeelgs node; '
          f'set {DOMAIN_VARIABLE} to a free domain (0-101) or a list of them', file=sys.stderr)
    return None


def wait_future(future, timeout=TIMEOUT):
    """Wait for an rclpy future completed by the spinning thread; return its result."""
    done = threading.Event()
    future.add_done_callback(lambda _: done.set())
    if not future.done() and not done.wait(timeout):
        raise TimeoutError(f'no answer within {timeout} s')
    return future.result()


class Client:
    """A node spinning in a background thread, calling the qeelgs node."""

    def __init__(self, rclpy):
        from rclpy.executors import SingleThreadedExecutor

        from qeelgs_ros.node.spinning import Spinner
        self.node = rclpy.create_node('qeelgs_demo')
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self.spinner = Spinner(self.executor, self.node, 'qeelgs-demo')

    def call(self, srv_type, name, request):
        """Call ``/qeelgs/<name>``; wait for the server first."""
        client = self.node.create_client(srv_type, f'/qeelgs/{name}')
        deadline = time.monotonic() + TIMEOUT
        while not client.service_is_ready():
            if time.monotonic() > deadline:
                raise TimeoutError(f'/qeelgs/{name} is not available')
            time.sleep(0.02)
        # A request sent before the server's reply writer has matched this client gets
        # no answer; the queries are idempotent, so ask again with a longer wait.
        for timeout in (TIMEOUT / 3, TIMEOUT, 2 * TIMEOUT):
            response = client.call(request, timeout_sec=timeout)
            if response is not None:
                return response
        raise TimeoutError(f'no answer from /qeelgs/{name}')

    def in_spin_thread(self, function, *args, **kwargs):
        """
        Call ``function`` in the spinning thread; return its result.

        rclpy's ActionClient records a request's future only after sending it,
        without a lock, so an immediate answer could be dropped if the spinning
        thread handled it first; sending from that thread avoids it.
        """
        return wait_future(self.executor.create_task(function, *args, **kwargs))

    def close(self):
        """Stop spinning, shut the executor down and destroy the node."""
        self.spinner.stop()
        self.executor.shutdown()
        self.node.destroy_node()


def compare(rows, label, online, offline):
    """Record one online/offline pair; return whether they are equal."""
    same = online == offline or (isinstance(online, float) and isinstance(offline, float)
                                 and math.isnan(online) and math.isnan(offline))
    rows.append((label, online, offline, same))
    return same


def execute_plan(client, goal_type, goal):
    """Run an ExecutePlan goal; return (status, result, commands, feedback messages)."""
    from rclpy.action import ActionClient
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Float64MultiArray
    commands, feedback = [], []
    subscription = client.node.create_subscription(
        Float64MultiArray, '/qeelgs/control_command', lambda msg: commands.append(list(msg.data)),
        QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
    action = ActionClient(client.node, goal_type, '/qeelgs/execute_plan')
    try:
        if not action.wait_for_server(timeout_sec=TIMEOUT):
            raise TimeoutError('/qeelgs/execute_plan is not available')
        time.sleep(0.3)  # let the command subscription match
        handle = wait_future(client.in_spin_thread(
            action.send_goal_async, goal,
            feedback_callback=lambda msg: feedback.append(msg.feedback)))
        response = wait_future(client.in_spin_thread(handle.get_result_async))
        deadline = time.monotonic() + 2.0
        expected = response.result.steps_published + (response.result.final_command != '')
        while len(commands) < expected and time.monotonic() < deadline:
            time.sleep(0.01)
        return response.status, response.result, commands, feedback
    finally:
        action.destroy()
        client.node.destroy_subscription(subscription)


def status_values(msg):
    """Return the key-value pairs of a DiagnosticStatus as a dict."""
    return {item.key: item.value for item in msg.values}


def wait_for(predicate, what, timeout=TIMEOUT):
    """Poll ``predicate()`` every 20 ms until it holds (TimeoutError naming ``what``)."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise TimeoutError(f'{what} within {timeout:g} s')
        time.sleep(0.02)


def closed_loop(client, offline, rows):
    """
    Run the plant and one feedback goal; return ``(result, feedback, plant status)`` and ok.

    The node must have the plant's state (``x0_source: state topic`` on
    /diagnostics) before the goal starts.  Each feedback command is compared
    with the offline policy applied to the state the node reports.
    """
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from qeelgs_interfaces.action import ExecutePlan
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    import numpy as np
    statuses, nodes = [], []
    reliable = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    plant_sub = client.node.create_subscription(DiagnosticStatus, '/qeelgs_plant/status',
                                                statuses.append, reliable)
    node_sub = client.node.create_subscription(DiagnosticArray, '/diagnostics',
                                               lambda msg: nodes.extend(msg.status), 10)
    log = tempfile.NamedTemporaryFile(prefix='qeelgs_demo_plant_', suffix='.log', delete=False)
    plant = start_plant(log)
    try:
        # The plant's statuses are volatile: match them before its first step can come.
        wait_for(lambda: plant_sub.get_publisher_count() > 0,
                 "the plant's status topic was not matched")
        wait_for(lambda: any(status_values(s).get('x0_source') == 'state topic' for s in nodes),
                 "the node did not report the plant's state")
        status, result, commands, feedback = execute_plan(
            client, ExecutePlan, ExecutePlan.Goal(p1=0.9, mode='feedback'))
        wait_for(lambda: any(status_values(s)['step'] == status_values(s)['steps']
                             for s in statuses), 'the plant did not reach the horizon')
        code = plant.wait(TIMEOUT)
    finally:
        stop(plant)
        log.close()
        client.node.destroy_subscription(plant_sub)
        client.node.destroy_subscription(node_sub)
    policy = offline.feedback(p1=0.9).policy
    same = all(list(f.command) == policy.command(f.step, np.asarray(f.state)).tolist()
               for f in feedback)
    ok = status_name(status) == 'SUCCEEDED' and code == 0 and len(feedback) > 0
    ok &= compare(rows, 'feedback commands == policy(state)', same, True)
    ok &= compare(rows, 'feedback stream == feedback + final',
                  [list(f.command) for f in feedback] + [[0.0]] == commands, True)
    if ok:
        os.unlink(log.name)
    else:
        print(f"qeelgs demo: the plant's log: {log.name}", file=sys.stderr)
    final = next(status_values(s) for s in statuses
                 if status_values(s)['step'] == status_values(s)['steps'])
    return (result, feedback, final, offline.feedback(p1=0.9).result), ok


def run_validation(client, goal_type, goal):
    """Run a Validate goal; return (status, result)."""
    from rclpy.action import ActionClient
    action = ActionClient(client.node, goal_type, '/qeelgs/validate')
    try:
        if not action.wait_for_server(timeout_sec=TIMEOUT):
            raise TimeoutError('/qeelgs/validate is not available')
        handle = wait_future(client.in_spin_thread(action.send_goal_async, goal))
        response = wait_future(client.in_spin_thread(handle.get_result_async), timeout=120.0)
        return response.status, response.result
    finally:
        action.destroy()


def status_name(status):
    """Return the name of an action goal status (``SUCCEEDED``, ``CANCELED``, ...)."""
    from action_msgs.msg import GoalStatus
    names = {getattr(GoalStatus, n): n[len('STATUS_'):] for n in dir(GoalStatus)
             if n.startswith('STATUS_')}
    return names.get(status, str(status))


def main():
    """Run the demo; return the exit code."""
    import numpy as np
    from qeelgs_interfaces.action import ExecutePlan, Validate
    from qeelgs_interfaces.srv import (ComputeMinEnergy, ComputeProbability, ComputeSnr,
                                       PlanTrajectory)
    import rclpy

    from qeelgs_ros.engine import Solver
    from qeelgs_ros.params import load_model

    if private_domain(rclpy) is None:
        return 1
    print(f'qeelgs demo: node on {os.path.relpath(PARAMS, ROOT)}, '
          f"ROS_DOMAIN_ID={os.environ['ROS_DOMAIN_ID']} (private), discovery on localhost")
    log = tempfile.NamedTemporaryFile(prefix='qeelgs_demo_node_', suffix='.log', delete=False)
    process = start_node(log)
    client = Client(rclpy)
    offline = Solver(load_model(PARAMS))
    rows = []
    ok = True
    try:
        energy = client.call(ComputeMinEnergy, 'compute_min_energy',
                             ComputeMinEnergy.Request(p1=0.9, p0=0.7))
        expected = offline.min_energy(p1=0.9, p0=0.7)
        ok &= energy.success
        for name in ('e_min', 'e_min_zoh', 'e_min_discrete', 'r2', 'beta', 'z_gap'):
            ok &= compare(rows, f'energy.{name}', getattr(energy, name), getattr(expected, name))

        snr = client.call(ComputeSnr, 'compute_snr', ComputeSnr.Request())
        expected = offline.snr()
        ok &= snr.success
        for name in ('r2', 'w_wc_w', 'w_v_w'):
            ok &= compare(rows, f'snr.{name}', getattr(snr, name), getattr(expected, name))

        budget = energy.e_min
        probability = client.call(ComputeProbability, 'compute_probability',
                                  ComputeProbability.Request(energy=budget, p0=0.7))
        expected = offline.probability_at_energy(budget, p0=0.7)
        ok &= probability.success
        for name in ('p1_max', 'p1_min', 'q1_max'):
            ok &= compare(rows, f'probability.{name}', getattr(probability, name),
                          getattr(expected, name))

        plan = client.call(PlanTrajectory, 'plan_trajectory',
                           PlanTrajectory.Request(p1=0.9, p0=0.7, publish=True))
        expected = offline.plan(p1=0.9, p0=0.7)
        ok &= plan.success
        ok &= compare(rows, 'plan.energy', plan.trajectory.energy, expected.energy)
        ok &= compare(rows, 'plan.u (all rows equal)',
                      bool(np.array_equal(np.asarray(plan.trajectory.u), expected.u.ravel())),
                      True)

        status, result, commands, feedback = execute_plan(
            client, ExecutePlan, ExecutePlan.Goal(p1=0.9, p0=0.7))
        # One command per step, then the final command (final_command: zero).
        ok &= result.success and len(commands) == expected.steps + 1
        ok &= compare(rows, 'execute_plan commands == plan.u',
                      bool(np.array_equal(np.array(commands[:-1]), expected.u)), True)
        ok &= compare(rows, 'execute_plan final command', commands[-1], [0.0])

        v_status, validation = run_validation(client, Validate,
                                              Validate.Goal(p1=0.9, p0=0.7, paths=20000, seed=1))
        ok &= validation.success

        closed = client.call(ComputeMinEnergy, 'compute_min_energy',
                             ComputeMinEnergy.Request(p1=0.9, p0=0.7, feedback=True))
        expected = offline.feedback(p1=0.9, p0=0.7).result
        ok &= closed.success
        for name in ('e_min_feedback', 'e_min_feedback_zoh', 'kl_floor', 'feedback_ratio'):
            ok &= compare(rows, f'energy.{name}', getattr(closed, name), getattr(expected, name))
        loop, loop_ok = closed_loop(client, offline, rows)
        ok &= loop_ok
    except TimeoutError as error:
        print(f'qeelgs demo: error: {error}', file=sys.stderr)
        ok = False
        status = result = validation = loop = None
    finally:
        client.close()
        rclpy.try_shutdown()
        code = stop(process)
        log.close()

    print()
    print('The drone altitude gate, p0 = 0.7 -> p1 = 0.9 (ERRATA 1: E_min = 1.1465554336...)')
    if result is not None:
        print(f'  E_min (continuous)      {energy.e_min:.12g}')
        print(f'  E_min (ZOH, dt = 0.1 s) {energy.e_min_zoh:.12g}')
        print(f'  R_T^2                   {energy.r2:.12g}')
        print(f'  with a budget of E_min  p1 in [{probability.p1_min:.6g}, '
              f'{probability.p1_max:.6g}]')
        print(f'  plan                    {plan.trajectory.steps} steps, first command '
              f'{plan.trajectory.u[0]:.6g}, last {plan.trajectory.u[-1]:.6g}')
        print(f'  execute_plan            {status_name(status)}, {result.message}, '
              f'{len(commands)} commands and {len(feedback)} feedback messages received')
        if validation is not None:
            print(f'  validate (20000 paths)  {validation.message}; p1 estimate '
                  f'{validation.p1_estimate:.4f} +- {validation.p1_se:.4f} '
                  f'(expected {validation.p1_expected:.4f}), {status_name(v_status)}')
    if loop is not None:
        loop_result, loop_feedback, final, optimum = loop
        occurred = float(final['event_statistic']) >= 0.0
        print(f'  E_min with feedback     {closed.e_min_feedback:.12g} (continuous), '
              f'{closed.e_min_feedback_zoh:.12g} (ZOH); kl floor {closed.kl_floor:.6g}, '
              f'ratio {closed.feedback_ratio:.4f}')
        print()
        print(f'Closed loop: qeelgs_plant (seed {PLANT_SEED}) + ExecutePlan(mode=feedback), '
              f"p0 = {optimum.p0:.6g} (the plant's state) -> p1 = 0.9")
        print(f'  expected energy         {optimum.e_min_feedback_zoh:.6g} on average over '
              f'paths (open loop: {optimum.e_min_zoh:.6g})')
        print(f'  execute_plan            {loop_result.message}')
        print(f'  success probability     {loop_feedback[0].success_probability:.4f} at step '
              f'{loop_feedback[0].step}, {loop_feedback[-1].success_probability:.4f} at step '
              f'{loop_feedback[-1].step}')
        print(f'  energy used             {float(final["energy"]):.6g} '
              f'over {final["steps"]} steps')
        print(f'  event w^T x(T) >= a     {"occurred" if occurred else "missed"} '
              f'(w^T x(T) - a = {float(final["event_statistic"]):.4g})')
    print()
    print('Online (node) against offline (engine in this process):')
    width = max((len(label) for label, *_ in rows), default=10)
    for label, online, offline_value, same in rows:
        print(f'  {label:<{width}}  {online!r:>22}  {offline_value!r:>22}  '
              f'{"equal" if same else "DIFFERENT"}')
    agree = all(same for *_, same in rows)
    print(f'  {"all equal" if agree and rows else "mismatch"}: {len(rows)} numbers compared')
    print()
    success = ok and agree and code == 0
    if success:
        os.unlink(log.name)
        print(f'node stopped with SIGINT, exit code {code}')
    else:
        print(f'node stopped with SIGINT, exit code {code}; its log: {log.name}')
    return 0 if success else 1


if __name__ == '__main__':
    sys.exit(main())
