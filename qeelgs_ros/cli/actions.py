"""
``qeelgs query execute|validate|diagnostics``: the node's two actions and its status, from a shell.

``execute`` sends an ExecutePlan goal and shows a progress bar (tqdm, on
standard error) fed by the feedback; ``validate`` does the same for a
Validate goal.  Ctrl-C cancels the goal, waits for its final result and
prints it (exit code 130).  ``diagnostics`` prints the node's next
``/diagnostics`` status.

Exit codes: 0 the goal succeeded (``validate``: the checks ran; ``passed``
says whether they passed), 2 the node refused the goal (its message on
stderr), 1 anything else (aborted, preempted, or nothing within the
timeout, with what timed out), 130 canceled with Ctrl-C.
"""

import sys

from . import options
from .output import emit
from .session import QueryTimeout, RosSession

__all__ = ['register']

#: Default wait for the action server or the status [s].
DEFAULT_TIMEOUT = 5.0
#: ExecutePlan modes (``qeelgs_ros.node.goal_checks.EXECUTE_MODES``; not imported: no ROS here).
EXECUTE_MODES = ('zoh', 'discrete', 'feedback', 'feedback_discrete')
#: End of the name of the node's status on /diagnostics (``<full node name>: model``).
STATUS_SUFFIX = ': model'


def _rejection(goal, name):
    """Say why ``name`` rejected ``goal``: the engine's message when it needs no model."""
    from ..engine import ModelError
    from ..engine.equality import resolve
    try:
        for field in ('p1', 'p0'):
            resolve(field, getattr(goal, field, 0.0), getattr(goal, 'q' + field[1:], 0.0))
    except ModelError as error:
        return str(error)
    return f'{name} rejected the goal (the node logs the field and the reason)'


def _status_word(status):
    from action_msgs.msg import GoalStatus
    words = {GoalStatus.STATUS_SUCCEEDED: 'succeeded', GoalStatus.STATUS_CANCELED: 'canceled',
             GoalStatus.STATUS_ABORTED: 'aborted'}
    return words.get(status, f'status {status}')


def _plain(value):
    import math
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, (list, tuple)) or type(value).__name__ == 'array':
        return [_plain(item) for item in value]
    return value


def _record(status, result):
    record = {'status': _status_word(status)}
    for name in result.get_fields_and_field_types():
        record[name] = _plain(getattr(result, name))
    return record


def _progress(total, unit):
    from tqdm import tqdm
    return tqdm(total=total, unit=unit, file=sys.stderr, leave=False, dynamic_ncols=True,
                disable=None)


def _steps_of(session, node, args, timeout):
    """Return the number of steps the goal will run (from the node's parameters), or None."""
    from rcl_interfaces.srv import GetParameters
    names = ['horizon', 'sample_time']
    try:
        response = session.call(GetParameters, f'{node}/get_parameters',
                                GetParameters.Request(names=names), timeout)
    except QueryTimeout:
        return None
    horizon, sample_time = (value.double_value for value in response.values)
    horizon = args.horizon or horizon
    sample_time = args.sample_time or sample_time
    return int(round(horizon / sample_time)) if horizon > 0 and sample_time > 0 else None


def _run_goal(kind, action_type, goal, args, total, unit, advance):
    """Send ``goal``, follow it with a progress bar, cancel it on Ctrl-C; return the exit code."""
    from rclpy.action import ActionClient
    node = options.node_name(args.node)
    name = f'{node}/{"execute_plan" if kind == "execute" else "validate"}'
    with RosSession(f'qeelgs_{kind}') as session:
        if callable(total):
            total = total(session, node)
        action = ActionClient(session.node, action_type, name)
        bar = None
        try:
            session.wait_until(action.server_is_ready, args.timeout,
                               f'action server {name} not found')
            bar = _progress(total, unit)
            interrupted = False
            sent = handle = result_future = None
            try:
                sent = session.in_spin_thread(action.send_goal_async, goal,
                                              feedback_callback=lambda msg: advance(
                                                  bar, msg.feedback))
                handle = session.wait(sent, args.timeout, f'{name} did not answer the goal')
                if not handle.accepted:
                    sys.stderr.write(f'qeelgs query {kind}: error: {_rejection(goal, name)}\n')
                    return 2
                result_future = session.in_spin_thread(handle.get_result_async)
                response = session.wait(result_future, 1e9, f'{name} sent no result')
            except KeyboardInterrupt:
                if sent is None:
                    raise  # nothing was sent: nothing to cancel
                interrupted = True
                bar.close()
                sys.stderr.write(f'qeelgs query {kind}: canceling...\n')
                if handle is None:
                    handle = session.wait(sent, args.timeout, f'{name} did not answer the goal')
                if result_future is None:
                    result_future = session.in_spin_thread(handle.get_result_async)
                session.wait(session.in_spin_thread(handle.cancel_goal_async), args.timeout,
                             f'{name} did not answer the cancel request')
                response = session.wait(result_future, max(args.timeout, 30.0),
                                        f'{name} sent no result after the cancel')
        except QueryTimeout as error:
            sys.stderr.write(f'qeelgs query {kind}: error: {error}\n')
            return 1
        finally:
            if bar is not None:
                bar.close()
            action.destroy()
    record = _record(response.status, response.result)
    from action_msgs.msg import GoalStatus
    if kind == 'execute':
        # A goal the engine refused: aborted before streaming, with "field: reason".
        refused = (response.status == GoalStatus.STATUS_ABORTED
                   and response.result.steps_published == 0
                   and ':' in response.result.message)
    else:
        refused = not response.result.success
    if refused:
        sys.stderr.write(f'qeelgs query {kind}: error: {response.result.message}\n')
        return 2
    emit(kind, record, args.json)
    if interrupted:
        return 130
    return 0 if response.status == GoalStatus.STATUS_SUCCEEDED else 1


def execute(args):
    """``qeelgs query execute``: run an ExecutePlan goal with a progress bar."""
    from qeelgs_interfaces.action import ExecutePlan
    goal = ExecutePlan.Goal(p1=args.p1 or 0.0, q1=args.q1 or 0.0, p0=args.p0 or 0.0,
                            q0=args.q0 or 0.0, w=[float(x) for x in (args.w or [])],
                            horizon=args.horizon or 0.0, sample_time=args.sample_time or 0.0,
                            mode=args.mode or '')

    def advance(bar, feedback):
        bar.n = feedback.step + 1
        if feedback.estimate:  # a feedback mode: the success probability under the policy
            bar.set_postfix(skipped=feedback.steps_skipped, estimate=feedback.estimate,
                            success=f'{feedback.success_probability:.4f}', refresh=False)
        else:
            bar.set_postfix(skipped=feedback.steps_skipped, refresh=False)
        bar.refresh()

    def total(session, node):
        return _steps_of(session, node, args, args.timeout)
    return _run_goal('execute', ExecutePlan, goal, args, total, 'step', advance)


def validate(args):
    """``qeelgs query validate``: run a Validate goal (Monte Carlo checks) with a progress bar."""
    from qeelgs_interfaces.action import Validate
    goal = Validate.Goal(p1=args.p1 or 0.0, q1=args.q1 or 0.0, p0=args.p0 or 0.0,
                         q0=args.q0 or 0.0, paths=args.paths or 0, seed=args.seed or 0)

    def advance(bar, feedback):
        bar.n = round(1000 * feedback.fraction_done) / 10
        bar.set_postfix(estimate=f'{feedback.estimate:.4f}', se=f'{feedback.se:.1g}',
                        refresh=False)
        bar.refresh()
    return _run_goal('validate', Validate, goal, args, 100, '%', advance)


def diagnostics(args):
    """``qeelgs query diagnostics``: print the node's next status on /diagnostics."""
    import threading

    from diagnostic_msgs.msg import DiagnosticArray
    node = options.node_name(args.node)
    found = []
    arrived = threading.Event()

    def take(msg):
        for status in msg.status:
            if status.name.endswith(STATUS_SUFFIX) and status.hardware_id == node and not found:
                found.append(status)
                arrived.set()

    with RosSession('qeelgs_diagnostics') as session:
        session.node.create_subscription(DiagnosticArray, '/diagnostics', take, 10)
        if not arrived.wait(args.timeout):
            sys.stderr.write(f'qeelgs query diagnostics: error: no /diagnostics status from '
                             f'{node} within {args.timeout:g} s (it is published every '
                             'diagnostics_period s; is the node running?)\n')
            return 1
    status = found[0]
    levels = {0: 'OK', 1: 'WARN', 2: 'ERROR', 3: 'STALE'}
    level = status.level if isinstance(status.level, int) else ord(status.level)
    record = {'level': levels.get(level, str(level)), 'message': status.message}
    record.update((value.key, value.value) for value in status.values)
    emit('diagnostics', record, args.json)
    return 0


def register(kinds, parent):
    """Add ``execute``, ``validate`` and ``diagnostics`` to the ``query`` subcommands."""
    helps = {
        'execute': (execute, 'run the ExecutePlan action: plan, then stream the commands '
                             '(progress bar; Ctrl-C cancels)'),
        'validate': (validate, 'run the Validate action: Monte Carlo checks of the model '
                               '(progress bar; Ctrl-C cancels)'),
        'diagnostics': (diagnostics, "print the node's next /diagnostics status"),
    }
    for kind, (handler, text) in helps.items():
        sub = kinds.add_parser(kind, parents=[parent], help=text, description=text)
        options.add_node(sub, DEFAULT_TIMEOUT, 'the status' if kind == 'diagnostics'
                         else 'the action server')
        sub.add_argument('--json', action='store_true', help='print one JSON object')
        if kind in ('execute', 'validate'):
            options.add_target(sub, required=False)
            options.add_baseline(sub)
        if kind == 'execute':
            sub.add_argument('--w', type=options.vector,
                             help='event normal a,b,... (default: event.w)')
            sub.add_argument('--horizon', type=options.number,
                             help='horizon T [s] (default: horizon)')
            sub.add_argument('--mode', choices=EXECUTE_MODES, default='zoh',
                             help='zoh or discrete: stream the plan of that energy metric; '
                                  'feedback or feedback_discrete: run the closed-loop policy '
                                  'on the ~/state estimates')
            sub.add_argument('--sample-time', type=options.number,
                             help='ZOH sample time dt [s] (default: sample_time)')
        if kind == 'validate':
            sub.add_argument('--paths', type=int, help='simulated paths (default: '
                                                       'validate_paths)')
            sub.add_argument('--seed', type=int, help='random seed (default: validate_seed)')
        sub.set_defaults(handler=handler)
