"""
Offline subcommands: ``energy``, ``snr``, ``probability``, ``plan`` on a parameter file.

Each reads the parameter file with :mod:`qeelgs_ros.params` (the reader the node's
values agree with) and calls :class:`qeelgs_ros.engine.Solver` methods: the node
answers with the same calls and the same ``max_plan_steps`` limit (the file's, or
``--max-plan-steps``), which the solver enforces.
"""

from . import options
from .output import emit, write_csv
from ..engine import ModelError, Solver
from ..engine.records import energy_record, tidy_record
from ..engine.results import FEEDBACK_ABSENT
from ..params.model_parameters import model_from_parameters, plan_step_limit
from ..params.parameter_file import load_parameter_file


def load_solver(args):
    """Return the :class:`Solver` of ``args.params`` with its plan step limit."""
    params = load_parameter_file(args.params, args.node_name)
    limit = getattr(args, 'max_plan_steps', None)
    return Solver(model_from_parameters(params),
                  max_plan_steps=plan_step_limit(params) if limit is None else limit)


def _record(result):
    return tidy_record(result.to_dict())


def energy(args):
    """``qeelgs energy``: E_min and R_T^2 from p0 to p1, and the closed-loop minimum."""
    solver = load_solver(args)
    query = {'p1': args.p1, 'q1': args.q1, 'p0': args.p0, 'q0': args.q0, 'w': args.w,
             'horizon': args.horizon}
    result = solver.min_energy(**query)
    feedback = None
    if not args.open_loop:
        try:
            feedback = solver.feedback(**query).result
        except ModelError as error:
            # The open-loop answer stands; the closed loop says why it is absent.
            feedback = f'{FEEDBACK_ABSENT}: {error}'
    emit('energy', energy_record(result, feedback), args.json)
    return 0


def snr(args):
    """``qeelgs snr``: R_T^2, w^T W_c w, w^T V w and reachability."""
    emit('snr', _record(load_solver(args).snr(w=args.w, horizon=args.horizon)), args.json)
    return 0


def probability(args):
    """``qeelgs probability``: the highest and lowest probability an energy budget reaches."""
    result = load_solver(args).probability_at_energy(args.energy, p0=args.p0, q0=args.q0,
                                                     w=args.w, horizon=args.horizon)
    emit('probability', _record(result), args.json)
    return 0


def plan(args):
    """``qeelgs plan``: the optimal ZOH sequence (``--json`` with ``u``, or ``--csv FILE``)."""
    result = load_solver(args).plan(p1=args.p1, q1=args.q1, p0=args.p0, q0=args.q0, w=args.w,
                                    horizon=args.horizon, sample_time=args.sample_time,
                                    mode=args.mode)
    record = _record(result)
    stream = write_csv(args.csv, result.sample_time, result.u) if args.csv else None
    emit('plan', record, args.json, stream=stream, skip=() if args.json else ('u',))
    return 0


def add_file(sub):
    """``--params FILE`` and ``--node-name``: the parameter file and its node section."""
    sub.add_argument('--params', required=True, metavar='FILE', help='ROS 2 parameter YAML')
    sub.add_argument('--node-name', default='qeelgs',
                     help='node section to read (default: qeelgs)')


def register(subparsers, parent):
    """Add the offline subcommands to ``subparsers``; ``parent`` holds the common options."""
    commands = {
        'energy': (energy, 'minimal energy from p0 to p1, open loop and with state feedback',
                   (options.add_target, options.add_baseline)),
        'snr': (snr, 'controllability-to-noise ratio R_T^2', ()),
        'probability': (probability, 'probabilities reachable with an energy budget',
                        (options.add_energy, options.add_baseline)),
        'plan': (plan, 'optimal zero-order-hold command sequence',
                 (options.add_target, options.add_baseline, options.add_plan,
                  options.add_plan_steps)),
    }
    for name, (handler, text, adders) in commands.items():
        sub = subparsers.add_parser(name, parents=[parent], help=text, description=text)
        add_file(sub)
        for add in adders:
            add(sub)
        options.add_query(sub)
        if name == 'plan':
            options.add_csv(sub)
        if name == 'energy':
            sub.add_argument('--open-loop', action='store_true',
                             help='only the open-loop figures (the closed-loop optimum, which '
                                  'solves a dynamic program, is not computed)')
        sub.set_defaults(handler=handler)
