"""
``qeelgs query energy|snr|probability|plan|tradeoff``: the offline questions, asked of a node.

(``qeelgs query execute|validate|diagnostics``, the actions and the status,
are in :mod:`qeelgs_ros.cli.actions`.)

The options are those of the offline subcommands (without ``--params``) plus
``--node`` (default ``/qeelgs``) and ``--timeout``.  The output has the keys
and values of the offline command's output, so the two can be diffed.
``energy`` asks for the closed-loop figures too (``Solver.feedback``; ``--open-loop``: not);
``tradeoff`` takes comma-separated lists (``--p1 0.6,0.9`` or ``--q1`` or
``--energy``) and prints one row per point (``--json``: the arrays of
``TradeoffResult.to_dict()``).

Exit codes: 0 answered (an infeasible energy is an answer, ``feasible:
false``), 2 the node refused the request (its message on stderr, one line),
1 no answer within the timeout.

rclpy is imported inside the handler only: the offline subcommands work
without ROS.
"""

import sys

from . import actions, options
from .options import node_name
from .output import emit, write_csv
from .session import QueryTimeout, RosSession

#: kind -> (service type name, service name, help text).
SERVICES = {
    'energy': ('ComputeMinEnergy', 'compute_min_energy', 'minimal energy from p0 to p1'),
    'snr': ('ComputeSnr', 'compute_snr', 'controllability-to-noise ratio R_T^2'),
    'probability': ('ComputeProbability', 'compute_probability',
                    'probabilities reachable with an energy budget'),
    'plan': ('PlanTrajectory', 'plan_trajectory', 'optimal zero-order-hold command sequence'),
    'tradeoff': ('ComputeTradeoff', 'compute_tradeoff',
                 'open-loop and feedback energies of many targets (or the probabilities of '
                 'many budgets)'),
}
#: Default wait for the service and its answer [s].
DEFAULT_TIMEOUT = 5.0
#: A first trade-off of a baseline takes seconds: its default wait [s].
TRADEOFF_TIMEOUT = 60.0
#: Columns of the trade-off table: given targets, or given budgets.
TRADEOFF_COLUMNS = (('p1', 'q1', 'e_open', 'e_feedback', 'kl'),
                    ('energy', 'p1_open', 'q1_open', 'p1_feedback', 'q1_feedback'))


def _number(value):
    return 0.0 if value is None else float(value)


def build_request(kind, args, request_type):
    """Return the service request for ``args``; an option left out is 0 or empty (configured)."""
    request = request_type()
    fields = request.get_fields_and_field_types()
    arrays = ('p1', 'q1', 'energy') if kind == 'tradeoff' else ()
    for name in arrays:
        setattr(request, name, [float(x) for x in (getattr(args, name) or [])])
    for name in ('p1', 'q1', 'p0', 'q0', 'horizon', 'energy', 'sample_time'):
        if name in fields and name not in arrays:
            setattr(request, name, _number(getattr(args, name, None)))
    if 'w' in fields:
        request.w = [float(x) for x in (args.w or [])]
    if kind == 'plan':
        request.mode = args.mode or ''
        request.publish = bool(args.publish)
    if kind == 'energy':
        request.feedback = not args.open_loop
    return request


def emit_tradeoff(record, as_json, stream=None):
    """Print a trade-off record: one JSON object, or its figures and one row per point."""
    stream = stream or sys.stdout
    if as_json:
        emit('tradeoff', record, True, stream=stream)
        return
    columns = TRADEOFF_COLUMNS[record.get('p1') is None]
    stream.write('Energy-probability trade-off: open loop and feedback\n')
    for key, value in record.items():
        if key not in TRADEOFF_COLUMNS[0] + TRADEOFF_COLUMNS[1]:
            stream.write(f'  {key:<10}  {"-" if value is None else value}\n')
    stream.write('  ' + '  '.join(f'{name:>22}' for name in columns) + '\n')
    for row in zip(*(record[name] for name in columns)):
        stream.write('  ' + '  '.join(f'{"-" if x is None else f"{x:.15g}":>22}' for x in row)
                     + '\n')


def call_service(srv_type, name, request, timeout):
    """
    Call ``name`` once from a short-lived node (:class:`RosSession`); return the response.

    Raises
    ------
    QueryTimeout
        Saying whether the service was not found or did not answer.

    """
    with RosSession() as session:
        return session.call(srv_type, name, request, timeout)


def _handler(kind):
    def run(args):
        from qeelgs_interfaces import srv

        from ..node import conversions
        type_name, service, _ = SERVICES[kind]
        srv_type = getattr(srv, type_name)
        name = f'{node_name(args.node)}/{service}'
        try:
            response = call_service(srv_type, name,
                                    build_request(kind, args, srv_type.Request), args.timeout)
        except QueryTimeout as error:
            sys.stderr.write(f'qeelgs query {kind}: error: {error}\n')
            return 1
        if not response.success:
            message = ' '.join(response.message.split())
            sys.stderr.write(f'qeelgs query {kind}: error: {message}\n')
            return 2
        energy = getattr(args, 'energy', None)
        record = conversions.record_from_response(kind, response, energy=energy)
        stream = None
        if kind == 'plan' and args.csv:
            stream = write_csv(args.csv, response.trajectory.sample_time,
                               conversions.trajectory_rows(response.trajectory))
        if kind == 'tradeoff':
            emit_tradeoff(record, args.json)
            return 0
        emit(kind, record, args.json, stream=stream,
             skip=('u',) if kind == 'plan' and not args.json else ())
        return 0
    run.__doc__ = f'``qeelgs query {kind}``: {SERVICES[kind][2]}, answered by the node.'
    return run


def add_tradeoff_points(parser):
    """``--p1 LIST | --q1 LIST | --energy LIST``: the points of a trade-off."""
    group = parser.add_mutually_exclusive_group(required=True)
    group.add_argument('--p1', type=options.vector, help='targets a,b,... in (0, 1)')
    group.add_argument('--q1', type=options.vector, help='target complements a,b,...')
    group.add_argument('--energy', type=options.vector, help='energy budgets a,b,... (>= 0)')


def register(subparsers, parent):
    """Add ``query`` and its kinds to ``subparsers``; ``parent`` holds the common options."""
    text = 'ask a running qeelgs node (the offline questions, answered online)'
    query = subparsers.add_parser('query', parents=[parent], help=text, description=text)
    kinds = query.add_subparsers(dest='kind', metavar='KIND', required=True)
    adders = {
        'energy': (options.add_target, options.add_baseline),
        'snr': (),
        'probability': (options.add_energy, options.add_baseline),
        'plan': (options.add_target, options.add_baseline, options.add_plan),
        'tradeoff': (add_tradeoff_points, options.add_baseline),
    }
    for kind, (_, _, help_text) in SERVICES.items():
        sub = kinds.add_parser(kind, parents=[parent], help=help_text, description=help_text)
        slow = kind in ('tradeoff', 'energy')  # a first closed-loop question takes seconds
        options.add_node(sub, TRADEOFF_TIMEOUT if slow else DEFAULT_TIMEOUT,
                         'the service and its answer')
        for add in adders[kind]:
            add(sub)
        options.add_query(sub)
        if kind == 'plan':
            options.add_csv(sub)
            sub.add_argument('--publish', action='store_true',
                             help='the node also publishes the plan on ~/control_trajectory')
        if kind == 'energy':
            sub.add_argument('--open-loop', action='store_true',
                             help='only the open-loop figures (feedback: false; the closed-loop '
                                  'optimum, a dynamic program, is not computed)')
        sub.set_defaults(handler=_handler(kind))
    actions.register(kinds, parent)
