"""
Section: the closed-loop (feedback) optimum -- query, policy lookup, trade-off.

Reproduce every figure with ``python bench/run_all.py --only feedback`` (add
``--quick`` for fewer repetitions); each record carries that command.

* The feedback query ``Solver.feedback`` (continuous HJB, both sampled metrics and
  the policy) for a random stable plant with n = 10, m = 3, N = 100 ZOH steps:
  cold (the first query of a new plant: kappa range, HJB profile and transition
  kernels built), a new target on a warm plant (what a node answers), and the
  memoized repeat; and ``closed_loop`` with one metric, as the node's policy needs.
* How one metric's query grows with N and with the grid of the dynamic program
  (the engine's default grid, and fixed spacings; with the grid error estimate
  of each row).
* One policy lookup (state estimate -> command) per step, beside the bare
  ``c_k @ x`` it contains and the lookup with per-input limits, timed
  interleaved in the same run.
* The trade-off of 1,000 targets in one call (closed form on a constant-kappa
  plant, the HJB curve on the drone) against one cached E_min query: warm (the
  memoized curve) and the first call for the baseline (which builds it).

Ratios are formed per repetition of interleaved measurements (median, min-max).
"""

import itertools

import numpy as np
from qeelgs_ros.engine import feedback_tradeoff, Model, Solver
from qeelgs_ros.engine.equality import resolve
from qeelgs_ros.engine.feedback import closed_loop
from qeelgs_ros.engine.feedback_tradeoff import tradeoff

from . import common

NAME = 'feedback'
TITLE = 'Closed loop: feedback query, policy lookup, trade-off'
COMMAND = 'python bench/run_all.py --only feedback'
STATE_DIM = 10
INPUTS = 3
HORIZON = 1.0
STEPS = 100
P1, P0 = 0.9, 0.5
TARGET_QUERY = 0.1
TARGET_LOOKUP = 50e-6
TARGET_TRADEOFF_RATIO = 5.0
TRADEOFF_POINTS = 1000
#: (steps, grid spacing; None: the engine's default) of the growth table.
GROWTH = ((25, None), (50, None), (100, None), (200, None), (400, None), (100, 0.01),
          (100, 0.005))


def _plant(steps=STEPS, variant=0):
    """Return the n = 10 plant; ``variant`` scales Sigma by ``1 + variant 1e-9`` (a new plant)."""
    A, B, Sigma = common.stable_system(STATE_DIM, INPUTS, HORIZON, 10.0, seed=110)
    return Model.create(A=A, B=B, Sigma=Sigma * (1.0 + variant * 1e-9), horizon=HORIZON,
                        w=np.ones(STATE_DIM), sample_time=HORIZON / steps)


def _query(solver, steps, grid_step=None, p1=P1):
    cache = solver.cache
    return closed_loop(solver.model, cache.effort, cache.horizon(HORIZON), resolve('p1', p1),
                       resolve('p0', P0), sampled=cache.sampled(HORIZON, HORIZON / steps),
                       metrics=('zoh',), grid_step=grid_step)


def _targets():
    """Distinct targets near P1: each call is a new question (no memo hit)."""
    return (P1 + 1e-4 * k for k in itertools.count(1))


def _solver_queries(reps, budget):
    """Cold, new-target and memoized ``Solver.feedback`` and one-metric ``closed_loop``."""
    variants = itertools.count(1)
    solvers = {}

    def new_plant():
        variant = next(variants)
        solver = Solver(_plant(variant=variant)).warm()
        solvers['last'] = solver
        return solver

    pending = [new_plant()]

    def cold():
        # The plant's Gramians are warm (the node computes them when configured).
        solver = pending.pop()
        solver.feedback(p1=P1, p0=P0)
        pending.append(new_plant())

    warm = Solver(_plant()).warm()
    warm.feedback(p1=P1, p0=P0)
    targets, metric_targets = _targets(), _targets()

    def new_target():
        warm.feedback(p1=next(targets), p0=P0)

    def memo():
        warm.feedback(p1=P1, p0=P0)

    def one_metric():
        _query(warm, STEPS, p1=next(metric_targets))

    numbers = {'cold': 1, 'new_target': 1, 'one_metric': 1, 'memo': common.inner_number(memo)}
    timing = common.interleaved({'cold': cold, 'new_target': new_target, 'memo': memo,
                                 'one_metric': one_metric}, reps, numbers=numbers,
                                budget=budget, min_reps=2)
    result = warm.feedback(p1=P1, p0=P0).result
    return {'time_s': timing, 'e_min_feedback': result.e_min_feedback,
            'e_min_feedback_error': result.e_min_feedback_error,
            'e_min_feedback_zoh': result.e_min_feedback_zoh,
            'e_min_feedback_zoh_grid_error': result.e_min_feedback_zoh_grid_error,
            'e_min_feedback_discrete': result.e_min_feedback_discrete, 'method': result.method,
            'command': COMMAND}


def _growth_rows(reps, budget):
    rows = []
    for steps, grid_step in GROWTH:
        solver = Solver(_plant(steps)).warm()
        answer = _query(solver, steps, grid_step)
        targets = _targets()
        timing = common.interleaved(
            {'query': lambda: _query(solver, steps, grid_step, p1=next(targets))}, reps,
            numbers={'query': 1}, budget=budget, min_reps=2)
        result = answer.result
        rows.append({'steps': steps, 'grid_step': answer.policy.grid.step,
                     'default_grid': grid_step is None,
                     'grid_nodes': answer.policy.grid.size,
                     'time_s': timing['query'], 'e_min': result.e_min,
                     'e_min_feedback': result.e_min_feedback,
                     'e_min_feedback_zoh': result.e_min_feedback_zoh,
                     'grid_error': result.e_min_feedback_zoh_grid_error,
                     'method': result.method})
    return rows


def _lookup(reps, budget):
    solver = Solver(_plant()).warm()
    policy = _query(solver, STEPS).policy
    x = np.random.default_rng(1).standard_normal(STATE_DIM) * 0.1

    def lookup():
        for k in range(policy.steps):
            policy.command(k, x)

    def dot():
        for k in range(policy.steps):
            policy.statistic[k] @ x

    # Per-input limits at half of each input's largest command from x.
    largest = np.max([np.abs(policy.command(k, x)) for k in range(policy.steps)], axis=0)
    limited_policy = policy.with_max_command(tuple(0.5 * largest))

    def limited():
        for k in range(limited_policy.steps):
            limited_policy.command(k, x)

    calls = {'lookup': lookup, 'dot': dot, 'limited': limited}
    numbers = {key: common.inner_number(call) for key, call in calls.items()}
    timing = common.interleaved(calls, reps, numbers=numbers, budget=budget)
    per_step = {key: common.summarize([s / policy.steps for s in value['samples']])
                for key, value in timing.items()}
    return {'per_step_s': per_step, 'ratio_lookup_dot': common.ratio(timing['lookup'],
                                                                     timing['dot']),
            'command': COMMAND}


def _tradeoff(reps, budget):
    out = {}
    plants = {
        'closed_form': Model.create(A=[[-0.5, 1.0], [0.0, -1.0]], B=np.eye(2),
                                    Sigma=[[0.5, 0.1], [0.1, 0.3]], horizon=1.0, w=[1.0, 0.5]),
        'hjb': Model.create(A=[[0, 1], [0, 0]], B=[[0], [1]], Sigma=0.25 * np.eye(2),
                            horizon=1.0, w=[1, 0]),
    }
    targets = np.linspace(0.05, 0.995, TRADEOFF_POINTS)
    for name, model in plants.items():
        solver = Solver(model).warm()
        cache = solver.cache
        base = resolve('p0', 0.7)

        def curve():
            tradeoff(model, cache.effort, cache.horizon(1.0), base, p1=targets)

        def first():
            # The first call for the baseline: the memoized curve is built.
            feedback_tradeoff.clear_memo()
            curve()

        def single():
            solver.min_energy(p1=0.9, p0=0.7)

        numbers = {'curve': common.inner_number(curve), 'single': common.inner_number(single),
                   'first': 1}
        timing = common.interleaved({'curve': curve, 'first': first, 'single': single}, reps,
                                    numbers=numbers, budget=budget, min_reps=2)
        out[name] = {'time_s': timing, 'points': TRADEOFF_POINTS,
                     'ratio_curve_single': common.ratio(timing['curve'], timing['single']),
                     'ratio_first_single': common.ratio(timing['first'], timing['single']),
                     'command': COMMAND}
    return out


def run(quick=False, figures=None):
    """Run the section; returns the JSON-able record."""
    reps, budget = (3, 5.0) if quick else (7, 30.0)
    queries = _solver_queries(reps, budget)
    rows = _growth_rows(reps, budget)
    lookup = _lookup(reps, budget)
    curves = _tradeoff(reps, budget)
    times = queries['time_s']
    basis = 'absolute time, this machine and run (median)'
    targets = [
        common.target('feedback_query', f'Solver.feedback, new target, n = {STATE_DIM}, '
                      f'N = {STEPS}', times['new_target']['median'], TARGET_QUERY, 's',
                      basis=basis),
        common.target('feedback_query_cold', f'Solver.feedback, first query of a plant, '
                      f'n = {STATE_DIM}, N = {STEPS}', times['cold']['median'], TARGET_QUERY,
                      's', basis=basis),
        common.target('feedback_query_one_metric', 'closed_loop with the policy metric only',
                      times['one_metric']['median'], TARGET_QUERY, 's', basis=basis),
        common.target('feedback_query_memo', 'Solver.feedback, the same question again',
                      times['memo']['median'], TARGET_QUERY, 's', basis=basis),
        common.target('policy_lookup', 'policy lookup per step (state -> command)',
                      lookup['per_step_s']['lookup']['median'], TARGET_LOOKUP, 's',
                      basis='absolute time per step (median)'),
        common.target('policy_lookup_limited', 'the same with per-input max_command',
                      lookup['per_step_s']['limited']['median'], TARGET_LOOKUP, 's',
                      basis='absolute time per step (median)'),
    ]
    for name, text in (('closed_form', 'constant kappa'), ('hjb', 'HJB, drone')):
        for key, when in (('curve', 'memoized curve'), ('first', 'first call')):
            targets.append(common.target(
                f'tradeoff_{name}_{key}',
                f'trade-off of {TRADEOFF_POINTS} points / one E_min query ({text}, {when})',
                curves[name][f'ratio_{key}_single']['median'], TARGET_TRADEOFF_RATIO, '',
                basis='ratio, interleaved in one run'))
    table = [{'steps': row['steps'], 'grid_step': row['grid_step'],
              'default_grid': row['default_grid'], 'grid_nodes': row['grid_nodes'],
              'time_median_s': row['time_s']['median'], 'time_min_s': row['time_s']['min'],
              'time_max_s': row['time_s']['max'], 'e_min_feedback_zoh': row['e_min_feedback_zoh'],
              'grid_error': row['grid_error']} for row in rows]
    summary = (
        f'Solver.feedback, n = {STATE_DIM}, N = {STEPS}: new target '
        f'{common.fmt_summary(times["new_target"])}, first query of a plant '
        f'{common.fmt_summary(times["cold"])}, memoized {common.fmt_summary(times["memo"])}; '
        f'one metric {common.fmt_summary(times["one_metric"])}. Lookup per step '
        f'{common.fmt_summary(lookup["per_step_s"]["lookup"])} '
        f'({common.fmt_ratio(lookup["ratio_lookup_dot"])} x a bare c_k @ x; with per-input '
        f'limits {common.fmt_summary(lookup["per_step_s"]["limited"])}). Trade-off of '
        f'{TRADEOFF_POINTS} points / one E_min query: closed form '
        f'{common.fmt_ratio(curves["closed_form"]["ratio_curve_single"])} (first call '
        f'{common.fmt_ratio(curves["closed_form"]["ratio_first_single"])}), HJB '
        f'{common.fmt_ratio(curves["hjb"]["ratio_curve_single"])} (first call '
        f'{common.fmt_ratio(curves["hjb"]["ratio_first_single"])}). Reproduce: {COMMAND}.')
    return {'title': TITLE, 'quick': quick, 'environment': common.environment(),
            'summary': summary, 'targets': targets, 'table': table, 'queries': queries,
            'lookup': lookup, 'tradeoff': curves, 'command': COMMAND}


if __name__ == '__main__':
    import json
    import sys
    print(json.dumps(common.clean(run(quick='--quick' in sys.argv)), indent=1)[:4000])
