"""
Section: the closed-loop (feedback) optimum -- query, policy lookup, trade-off.

* The feedback query (continuous HJB plus the sampled dynamic program and its
  policy) for a random stable plant with n = 10, m = 3, N = 100 ZOH steps, and
  how it grows with N and with the grid of the dynamic program.
* One policy lookup (state estimate -> command) per step, beside the bare
  ``c_k @ x`` it contains, timed interleaved in the same run.
* The trade-off of 1,000 targets in one call (closed form on a constant-kappa
  plant, the memoized HJB curve on the drone) against one cached E_min query,
  and the first call on the drone, which builds the curve.

Ratios are formed per repetition of interleaved measurements (median, min-max).
"""

import time

import numpy as np
from qeelgs_ros.engine import feedback_tradeoff, Model, Solver
from qeelgs_ros.engine.equality import resolve
from qeelgs_ros.engine.feedback import closed_loop
from qeelgs_ros.engine.feedback_tradeoff import tradeoff

from . import common

NAME = 'feedback'
TITLE = 'Closed loop: feedback query, policy lookup, trade-off'
STATE_DIM = 10
INPUTS = 3
HORIZON = 1.0
STEPS = 100
P1, P0 = 0.9, 0.5
TARGET_QUERY = 0.1
TARGET_LOOKUP = 50e-6
TARGET_TRADEOFF_RATIO = 5.0
TRADEOFF_POINTS = 1000


def _plant(steps=STEPS):
    A, B, Sigma = common.stable_system(STATE_DIM, INPUTS, HORIZON, 10.0, seed=110)
    return Model.create(A=A, B=B, Sigma=Sigma, horizon=HORIZON, w=np.ones(STATE_DIM),
                        sample_time=HORIZON / steps)


def _query(solver, steps, grid_step=0.01):
    cache = solver.cache
    return closed_loop(solver.model, cache.effort, cache.horizon(HORIZON), resolve('p1', P1),
                       resolve('p0', P0), sampled=cache.sampled(HORIZON, HORIZON / steps),
                       metrics=('zoh',), grid_step=grid_step)


def _query_rows(reps, budget):
    rows = []
    for steps, grid_step in ((25, 0.01), (50, 0.01), (100, 0.01), (200, 0.01), (100, 0.02),
                             (100, 0.005)):
        solver = Solver(_plant(steps)).warm()
        answer = _query(solver, steps, grid_step)
        timing = common.interleaved({'query': lambda: _query(solver, steps, grid_step)}, reps,
                                    budget=budget, min_reps=2)
        result = answer.result
        rows.append({'steps': steps, 'grid_step': grid_step,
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

    numbers = {'lookup': common.inner_number(lookup), 'dot': common.inner_number(dot)}
    timing = common.interleaved({'lookup': lookup, 'dot': dot}, reps, numbers=numbers,
                                budget=budget)
    per_step = {key: common.summarize([s / policy.steps for s in value['samples']])
                for key, value in timing.items()}
    return {'per_step_s': per_step, 'ratio_lookup_dot': common.ratio(timing['lookup'],
                                                                     timing['dot'])}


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

        def single():
            solver.min_energy(p1=0.9, p0=0.7)

        numbers = {'curve': common.inner_number(curve), 'single': common.inner_number(single)}
        timing = common.interleaved({'curve': curve, 'single': single}, reps, numbers=numbers,
                                    budget=budget, min_reps=2)
        out[name] = {'time_s': timing, 'points': TRADEOFF_POINTS,
                     'ratio_curve_single': common.ratio(timing['curve'], timing['single'])}
        if name == 'hjb':
            # The first call for a plant and baseline builds the memoized curve.
            feedback_tradeoff.clear_memo()
            start = time.perf_counter()
            curve()
            out[name]['first_call_s'] = time.perf_counter() - start
    return out


def run(quick=False, figures=None):
    """Run the section; returns the JSON-able record."""
    reps, budget = (3, 5.0) if quick else (7, 30.0)
    rows = _query_rows(reps, budget)
    lookup = _lookup(reps, budget)
    curves = _tradeoff(reps, budget)
    base_row = next(row for row in rows if row['steps'] == STEPS and row['grid_step'] == 0.01)
    targets = [
        common.target('feedback_query', f'feedback query, n = {STATE_DIM}, N = {STEPS}',
                      base_row['time_s']['median'], TARGET_QUERY, 's',
                      basis='absolute time, this machine and run (median)'),
        common.target('policy_lookup', 'policy lookup per step (state -> command)',
                      lookup['per_step_s']['lookup']['median'], TARGET_LOOKUP, 's',
                      basis='absolute time per step (median)'),
        common.target('tradeoff_closed_form',
                      f'trade-off of {TRADEOFF_POINTS} points / one E_min query (constant kappa)',
                      curves['closed_form']['ratio_curve_single']['median'],
                      TARGET_TRADEOFF_RATIO, '', basis='ratio, interleaved in one run'),
        common.target('tradeoff_hjb',
                      f'trade-off of {TRADEOFF_POINTS} points / one E_min query (HJB, drone)',
                      curves['hjb']['ratio_curve_single']['median'], TARGET_TRADEOFF_RATIO, '',
                      basis='ratio, interleaved in one run'),
    ]
    table = [{'steps': row['steps'], 'grid_step': row['grid_step'],
              'grid_nodes': row['grid_nodes'],
              'time_median_s': row['time_s']['median'], 'time_min_s': row['time_s']['min'],
              'time_max_s': row['time_s']['max'], 'e_min_feedback_zoh': row['e_min_feedback_zoh'],
              'grid_error': row['grid_error']} for row in rows]
    query_time = common.fmt_summary(base_row['time_s'])
    lookup_time = common.fmt_summary(lookup['per_step_s']['lookup'])
    lookup_ratio = common.fmt_ratio(lookup['ratio_lookup_dot'])
    closed_ratio = common.fmt_ratio(curves['closed_form']['ratio_curve_single'])
    hjb_ratio = common.fmt_ratio(curves['hjb']['ratio_curve_single'])
    first_call = curves['hjb']['first_call_s']
    summary = (f'Feedback query n = {STATE_DIM}, N = {STEPS}: {query_time}; lookup per step '
               f'{lookup_time} ({lookup_ratio} x a bare c_k @ x); trade-off of '
               f'{TRADEOFF_POINTS} points / one E_min query: closed form {closed_ratio}, '
               f'HJB {hjb_ratio} (first call, building the curve: {first_call:.3g} s).')
    return {'title': TITLE, 'quick': quick, 'environment': common.environment(),
            'summary': summary, 'targets': targets, 'table': table, 'lookup': lookup,
            'tradeoff': curves}


if __name__ == '__main__':
    import json
    import sys
    print(json.dumps(common.clean(run(quick='--quick' in sys.argv)), indent=1)[:4000])
