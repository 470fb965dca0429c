"""
Closed-loop subcommands: ``policy`` (the sampled feedback policy) and ``tradeoff`` (both curves).

``qeelgs policy`` writes the table of :meth:`Solver.feedback`'s policy; ``qeelgs
tradeoff`` prints the open-loop and feedback energies of many targets (or the
probabilities of many budgets) from one :meth:`Solver.tradeoff` call and, with
``--png``, plots them.

Policy table (``--csv``), one row per step and grid node, nodes by increasing y::

    step, t_start, y, alpha, u0, ..., u{m-1}, success_probability, failure_probability

``y`` is the predicted terminal statistic ``y_k = c_k^T x`` (units of ``w^T x``;
``c_k`` is row k of ``statistic`` in ``--json``), ``alpha`` the policy's multiplier
there, ``u_i = alpha * directions[k][i]`` the command held on
``[t_start, t_start + dt)``, and ``success_probability = P(w^T x(T) >= a | y_k = y)``
under the policy (``failure_probability`` is its complement, tail-accurate).
Between nodes the policy interpolates linearly; beyond the ends it holds the end
values.  ``--json`` carries the same table as arrays (``y``; ``alpha``,
``success_probability``, ``failure_probability`` of shape steps x nodes;
``statistic`` steps x n; ``directions`` steps x m).
"""

import csv
import sys

import numpy as np

from . import options
from .offline import add_file, load_solver
from .output import emit
from ..engine import ModelError
from ..engine.records import tidy_record

__all__ = ['policy', 'policy_rows', 'policy_table', 'register', 'tradeoff', 'tradeoff_record',
           'write_tradeoff_png']

#: Keys of the closed-loop answer printed above the policy table.
POLICY_SUMMARY = ('feasible', 'p0', 'q0', 'p1', 'q1', 'horizon', 'sample_time', 'steps', 'mode',
                  'e_min_feedback', 'e_min_feedback_error', 'kl_floor', 'kappa_min',
                  'kappa_max', 'feedback_ratio', 'e_min')


def policy_table(policy):
    """
    Return the policy's table in physical units, nodes by increasing y.

    Returns
    -------
    dict
        ``y`` (nodes,), ``alpha``, ``success_probability``, ``failure_probability``
        (steps, nodes), ``statistic`` (steps, n), ``directions`` (steps, m).

    """
    y = policy.offset + policy.sign * policy.scale * policy.grid.points
    order = np.argsort(y, kind='stable')
    alpha = policy.sign * policy.alpha / policy.scale
    return {'y': y[order], 'alpha': alpha[:, order],
            'success_probability': policy.event_probability[:, order],
            'failure_probability': policy.event_complement[:, order],
            'statistic': policy.statistic, 'directions': policy.directions}


def policy_rows(policy):
    """Yield the CSV rows of the policy (header first); see the module docstring."""
    table = policy_table(policy)
    inputs = table['directions'].shape[1]
    yield (['step', 't_start', 'y', 'alpha'] + [f'u{i}' for i in range(inputs)]
           + ['success_probability', 'failure_probability'])
    for k in range(policy.steps):
        start = repr(k * policy.sample_time)
        commands = table['alpha'][k][:, np.newaxis] * table['directions'][k]
        for node, y in enumerate(table['y']):
            yield ([str(k), start, repr(float(y)), repr(float(table['alpha'][k, node]))]
                   + [repr(float(u)) for u in commands[node]]
                   + [repr(float(table['success_probability'][k, node])),
                      repr(float(table['failure_probability'][k, node]))])


def _write_policy_csv(path, policy):
    """Write the table to ``path`` (``-``: standard output); return the summary's stream."""
    if path == '-':
        csv.writer(sys.stdout).writerows(policy_rows(policy))
        sys.stdout.flush()
        return sys.stderr
    try:
        with open(path, 'w', newline='', encoding='utf-8') as stream:
            csv.writer(stream).writerows(policy_rows(policy))
    except OSError as error:
        raise ModelError('csv', f'cannot write {path!r}: {error.strerror}') from None
    sys.stderr.write(f'wrote {policy.steps * policy.grid.size} rows to {path}\n')
    return None


def policy(args):
    """Run ``qeelgs policy``: print or write the sampled feedback table (--json, --csv)."""
    solver = load_solver(args)
    closed = solver.feedback(p1=args.p1, q1=args.q1, p0=args.p0, q0=args.q0, w=args.w,
                             horizon=args.horizon, sample_time=args.sample_time,
                             mode=args.mode, limit_steps=True)
    result = closed.result.to_dict()
    if closed.policy is None:
        if not closed.result.feasible or closed.result.e_min_feedback == 0.0:
            raise ModelError('p1', closed.result.reason or 'the target is the baseline: the '
                             'policy commands nothing')
        raise ModelError('sample_time', 'no sample time is configured or given, or it does '
                         'not divide the horizon; give one')
    record = {key: result[key] for key in POLICY_SUMMARY}
    mode = args.mode
    record[f'e_min_feedback_{mode}'] = result[f'e_min_feedback_{mode}']
    record[f'e_min_feedback_{mode}_grid_error'] = result[f'e_min_feedback_{mode}_grid_error']
    record[f'e_min_{mode}'] = result[f'e_min_{mode}']
    table = policy_table(closed.policy)
    record.update(input_dim=int(table['directions'].shape[1]), grid_nodes=int(table['y'].size),
                  y_min=float(table['y'][0]), y_max=float(table['y'][-1]))
    stream = None
    if args.csv:
        stream = _write_policy_csv(args.csv, closed.policy)
    if args.json:
        record.update({key: value.tolist() for key, value in table.items()})
    elif not args.csv:
        record['reason'] = 'the table is written by --csv FILE or --json'
    emit('policy', tidy_record(record), args.json, stream=stream)
    return 0


def tradeoff_record(solver, result):
    """Return the JSON record of a :class:`TradeoffResult`, with the floor ``kl_floor``."""
    record = {key: value for key, value in result.to_dict().items()
              if getattr(result, key) is not None}
    if result.kl is not None:
        factor = 1.0 if solver.model.R is None else result.kappa_min
        record['kl_floor'] = (factor * np.asarray(result.kl)).tolist()
    return record


def _columns(record):
    """Column names of the text table: targets or budgets."""
    if 'energy' in record:
        return ['energy', 'p1_open', 'p1_feedback', 'q1_open', 'q1_feedback']
    return ['p1', 'q1', 'e_open', 'e_feedback', 'kl_floor']


def _print_table(record, stream):
    stream.write('Energy-probability trade-off: open loop and state feedback\n')
    for key in ('p0', 'q0', 'kappa_min', 'kappa_max', 'method'):
        value = record[key]
        text = 'inf' if value is None else (f'{value:.15g}' if isinstance(value, float)
                                            else str(value))
        stream.write(f'  {key:<9}  {text}\n')
    columns = _columns(record)
    stream.write('  ' + '  '.join(f'{name:>22}' for name in columns) + '\n')
    for row in zip(*(record[name] for name in columns)):
        stream.write('  ' + '  '.join(f'{value:>22.15g}' for value in row) + '\n')


def write_tradeoff_png(record, path):
    """
    Plot both curves to ``path``: feedback below open loop, the kl floor dashed.

    Targets: energy against p1; budgets: the probability each control reaches.
    """
    # Imported here: matplotlib is needed only for figures.
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    figure = Figure(figsize=(7.0, 4.2), dpi=110)
    FigureCanvasAgg(figure)
    axes = figure.subplots()
    x_key = 'energy' if 'energy' in record else 'p1'
    order = np.argsort(record[x_key])
    record = {key: np.asarray(value)[order] if isinstance(value, list) else value
              for key, value in record.items()}
    if 'energy' in record:
        axes.plot(record['energy'], record['p1_open'], 'o-', color='C0', ms=3,
                  label='open loop (matched filter)')
        axes.plot(record['energy'], record['p1_feedback'], 'o-', color='C1', ms=3,
                  label='state feedback')
        axes.set_xlabel('energy budget E (KL, dimensionless)')
        axes.set_ylabel('reachable probability p1')
    else:
        axes.plot(record['p1'], record['e_open'], 'o-', color='C0', ms=3,
                  label='open loop E_min(p1)')
        axes.plot(record['p1'], record['e_feedback'], 'o-', color='C1', ms=3,
                  label='state feedback e_min_feedback(p1)')
        axes.plot(record['p1'], record['kl_floor'], '--', color='0.35',
                  label='kl(p1 || p0) floor')
        axes.axvline(record['p0'], color='0.6', lw=0.8, ls=':')
        axes.set_xlabel('target probability p1')
        axes.set_ylabel('energy E (KL, dimensionless)')
    axes.set_title(f'Open loop against state feedback (p0 = {record["p0"]:.4g})')
    axes.grid(True, alpha=0.3)
    axes.legend(fontsize=8)
    figure.tight_layout()
    try:
        figure.savefig(path)
    except OSError as error:
        raise ModelError('png', f'cannot write {path!r}: {error.strerror}') from None


def tradeoff(args):
    """Run ``qeelgs tradeoff``: open-loop and feedback curves in one call (``--png FILE``)."""
    solver = load_solver(args)
    result = solver.tradeoff(p1=args.p1, q1=args.q1, energy=args.energy, p0=args.p0,
                             q0=args.q0, w=args.w, horizon=args.horizon)
    record = tradeoff_record(solver, result)
    if args.png:
        write_tradeoff_png(record, args.png)
    if args.json:
        emit('tradeoff', record, True)
    else:
        _print_table(record, sys.stdout)
    if args.png:
        sys.stderr.write(f'wrote {args.png}\n')
    return 0


def _add_policy_options(sub):
    options.add_target(sub)
    options.add_baseline(sub)
    options.add_plan(sub)
    options.add_plan_steps(sub)
    options.add_query(sub)
    sub.add_argument('--csv', metavar='FILE',
                     help='write the policy table as CSV; - writes it to standard output '
                          '(the summary then goes to standard error)')


def _add_tradeoff_options(sub):
    group = sub.add_mutually_exclusive_group(required=True)
    group.add_argument('--p1', type=options.vector, metavar='LIST',
                       help='target probabilities p1, comma-separated')
    group.add_argument('--q1', type=options.vector, metavar='LIST',
                       help='target complements 1 - p1, comma-separated (tail-accurate)')
    group.add_argument('--energy', type=options.vector, metavar='LIST',
                       help='energy budgets >= 0, comma-separated: the probability each reaches')
    options.add_baseline(sub)
    options.add_query(sub)
    sub.add_argument('--png', metavar='FILE', help='also plot both curves to a PNG file')


def register(subparsers, parent):
    """Add ``policy`` and ``tradeoff`` to ``subparsers``; ``parent`` holds common options."""
    commands = {
        'policy': (policy, 'sampled state-feedback policy: its table per step and grid node',
                   _add_policy_options),
        'tradeoff': (tradeoff, 'open-loop and feedback energies of many targets or budgets',
                     _add_tradeoff_options),
    }
    for name, (handler, text, add) in commands.items():
        sub = subparsers.add_parser(name, parents=[parent], help=text, description=text)
        add_file(sub)
        add(sub)
        sub.set_defaults(handler=handler)
