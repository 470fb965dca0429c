"""
Offline subcommands: ``energy``, ``snr``, ``probability``, ``plan`` on a parameter file.

Each loads the model with :func:`qeelgs_ros.params.config.load_model` and calls
one :class:`qeelgs_ros.engine.Solver` method: the node answers with the same calls.
"""

from . import options
from .output import emit, write_csv
from ..engine import Solver
from ..params.config import load_model

_SAMPLED_KEYS = ('sample_time', 'steps', 'e_min_zoh', 'e_min_discrete', 'r2_zoh', 'r2_discrete')


def _solver(args):
    return Solver(load_model(args.params, args.node_name))


def _record(result):
    record = result.to_dict()
    for key in _SAMPLED_KEYS:
        if key in record and record[key] is None:
            del record[key]
    if not record.get('reason'):
        record.pop('reason', None)
    return record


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
    result = _solver(args).plan(p1=args.p1, q1=args.q1, p0=args.p0, q0=args.q0, w=args.w,
                                horizon=args.horizon, sample_time=args.sample_time, mode=args.mode)
    record = _record(result)
    if args.csv:
        write_csv(args.csv, result.sample_time, result.u)
    emit('plan', record, args.json, skip=() if args.json else ('u',))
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
            sub.add_argument('--csv', metavar='FILE', help='also write the sequence as CSV')
        sub.set_defaults(handler=handler)
