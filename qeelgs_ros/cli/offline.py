"""
Offline subcommands: ``energy``, ``snr``, ``probability``, ``plan`` on a parameter file.

Each reads the parameter file with :mod:`qeelgs_ros.params` (the reader the node's
values agree with) and calls one :class:`qeelgs_ros.engine.Solver` method: the node
answers with the same calls and the same ``max_plan_steps`` limit.
"""

from . import options
from .output import emit, write_csv
from .records import tidy_record
from ..engine import Solver
from ..params.model_parameters import check_plan_steps, model_from_parameters, plan_step_limit
from ..params.parameter_file import load_parameter_file


def _load(args):
    """Return the file's flat parameters and its :class:`Solver`."""
    params = load_parameter_file(args.params, args.node_name)
    return params, Solver(model_from_parameters(params))


def _solver(args):
    return _load(args)[1]


def _record(result):
    return tidy_record(result.to_dict())


def energy(args):
    """``qeelgs energy``: E_min and R_T^2 from p0 to p1."""
    result = _solver(args).min_energy(p1=args.p1, q1=args.q1, p0=args.p0, q0=args.q0, w=args.w,
                                      horizon=args.horizon)
    emit('energy', _record(result), args.json)
    return 0


def snr(args):
    """``qeelgs snr``: R_T^2, w^T W_c w, w^T V w and reachability."""
    emit('snr', _record(_solver(args).snr(w=args.w, horizon=args.horizon)), args.json)
    return 0


def probability(args):
    """``qeelgs probability``: the highest and lowest probability an energy budget reaches."""
    result = _solver(args).probability_at_energy(args.energy, p0=args.p0, q0=args.q0, w=args.w,
                                                 horizon=args.horizon)
    emit('probability', _record(result), args.json)
    return 0


def plan(args):
    """``qeelgs plan``: the optimal ZOH sequence (``--json`` with ``u``, or ``--csv FILE``)."""
    params, solver = _load(args)
    check_plan_steps(solver.model, args.horizon, args.sample_time, plan_step_limit(params))
    result = solver.plan(p1=args.p1, q1=args.q1, p0=args.p0, q0=args.q0, w=args.w,
                         horizon=args.horizon, sample_time=args.sample_time, mode=args.mode)
    record = _record(result)
    stream = write_csv(args.csv, result.sample_time, result.u) if args.csv else None
    emit('plan', record, args.json, stream=stream, skip=() if args.json else ('u',))
    return 0


def register(subparsers, parent):
    """Add the offline subcommands to ``subparsers``; ``parent`` holds the common options."""
    commands = {
        'energy': (energy, 'minimal energy from p0 to p1',
                   (options.add_target, options.add_baseline)),
        'snr': (snr, 'controllability-to-noise ratio R_T^2', ()),
        'probability': (probability, 'probabilities reachable with an energy budget',
                        (options.add_energy, options.add_baseline)),
        'plan': (plan, 'optimal zero-order-hold command sequence',
                 (options.add_target, options.add_baseline, options.add_plan)),
    }
    for name, (handler, text, adders) in commands.items():
        sub = subparsers.add_parser(name, parents=[parent], help=text, description=text)
        sub.add_argument('--params', required=True, metavar='FILE', help='ROS 2 parameter YAML')
        sub.add_argument('--node-name', default='qeelgs',
                         help='node section to read (default: qeelgs)')
        for add in adders:
            add(sub)
        options.add_query(sub)
        if name == 'plan':
            options.add_csv(sub)
        sub.set_defaults(handler=handler)
