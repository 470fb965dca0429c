"""
Section 2: discrete Gramians over long horizons, doubling against the O(N) recursion.

The engine's ``discrete_gramians(A_d, [Sigma_d, B_d M_d^+ B_d^T], N)`` walks
the bits of N (cost O(n^3 log N)); the paper's recursion
``S <- Q + A_d S A_d^T`` costs O(N n^3).  Plant: n = 10, m = 3, exact ZOH at
dt = 1 ms, N = 10^2 .. 10^6 steps.  Besides the bare Gramians, the full
sampled-data build of the engine (``GramianCache(model).sampled(T, dt)``:
discretization, effort factor, three discrete Gramians) is timed at every N.
"""

import numpy as np
from qeelgs_ros.engine import GramianCache, Model
from qeelgs_ros.engine.control import effort_factor
from qeelgs_ros.engine.discretize import discretize_zoh
from qeelgs_ros.engine.gramians import discrete_gramians

from . import common
from .paper_method import recursion_discrete_gramians

NAME = 'horizon'
TITLE = 'Discrete horizon scaling: doubling vs the O(N) recursion'
STATE_DIM = 10
INPUTS = 3
SAMPLE_TIME = 1e-3
STEPS = (100, 300, 1000, 3000, 10**4, 3 * 10**4, 10**5, 3 * 10**5, 10**6)
#: Largest N of the recursion in quick mode.
QUICK_RECURSION_MAX = 10**5
TARGET_N = 10**6
TARGET_SPEEDUP = 1000.0
TARGET_TIME = 20e-3
#: Largest log-log slope of time against N accepted as "growing like log N".
TARGET_SLOPE = 0.25


def _plant():
    A, B, Sigma = common.stable_system(STATE_DIM, INPUTS, 1.0, 10.0, seed=2)
    chain = discretize_zoh(A, B, Sigma, SAMPLE_TIME)
    weights = [chain.Sigma_d, effort_factor(chain.B_d, chain.Sigma_d).gram_weight]
    return A, B, Sigma, chain, weights


def _operations(steps):
    """Doublings plus increments of the bit walk: ``floor(log2 N) + popcount(N) - 1``."""
    return steps.bit_length() - 1 + bin(steps).count('1') - 1


def _fit(steps, times):
    """
    Log-log slope of time against N, and the line ``t = a + b k(N)`` with its R^2.

    ``k(N)`` is the number of doubling and increment steps (:func:`_operations`),
    which is between ``log2 N`` and ``2 log2 N``.
    """
    x = np.log(np.asarray(steps, dtype=float))
    y = np.log(np.asarray(times, dtype=float))
    slope = float(np.polyfit(x, y, 1)[0])
    ops = np.array([_operations(s) for s in steps], dtype=float)
    t = np.asarray(times, dtype=float)
    b, a = np.polyfit(ops, t, 1)
    residual = t - (a + b * ops)
    spread = float(((t - t.mean()) ** 2).sum())
    r2 = 1.0 - float(residual @ residual) / spread if spread > 0 else 1.0
    return {'loglog_slope': slope, 'per_step_s': float(b), 'offset_s': float(a),
            'r2_linear_in_steps': r2}


def run(quick=False, figures=None):
    """Run the section; returns the JSON-able record."""
    figures = figures or common.DEFAULT_FIGURES
    env = common.environment()
    A, B, Sigma, chain, weights = _plant()
    reps = 3 if quick else 7
    recursion_max = QUICK_RECURSION_MAX if quick else max(STEPS)
    # One warm-up of the recursion on a short horizon (a long one would only cost time).
    recursion_discrete_gramians(chain.A_d, weights, 100)
    rows = []
    for steps in STEPS:
        horizon = steps * SAMPLE_TIME
        model = Model.create(A=A, B=B, Sigma=Sigma, horizon=horizon, w=np.ones(STATE_DIM),
                             sample_time=SAMPLE_TIME)
        fns = {'doubling': lambda n=steps: discrete_gramians(chain.A_d, weights, n),
               'sampled_build': lambda m=model, t=horizon: GramianCache(m).sampled(t, SAMPLE_TIME)}
        numbers = {}
        with_recursion = steps <= recursion_max
        if with_recursion:
            fns['recursion'] = lambda n=steps: recursion_discrete_gramians(chain.A_d, weights, n)
            numbers['recursion'] = 1
        # The recursion was warmed up once above, on a short horizon.
        budget = 4.0 if quick else (20.0 if steps >= 3 * 10**5 else 10.0)
        timing = common.interleaved(fns, reps, numbers=numbers,
                                    warmup=('doubling', 'sampled_build'), budget=budget)
        row = {'steps': steps, 'horizon_s': horizon, 'reps': timing['doubling']['reps'],
               'reps_planned': reps, 'budget_s': budget,
               'doubling_steps': _operations(steps),
               'time_s': timing}
        if with_recursion:
            row['speedup'] = common.ratio(timing['recursion'], timing['doubling'])
            _, ours = discrete_gramians(chain.A_d, weights, steps)
            theirs = recursion_discrete_gramians(chain.A_d, weights, steps)
            row['agreement'] = max(common.relative_error(o, t) for o, t in zip(ours, theirs))
        rows.append(row)
    fit = _fit([row['steps'] for row in rows],
               [row['time_s']['doubling']['median'] for row in rows])
    last = rows[-1]
    speedup = last.get('speedup', {}).get('median') if last['steps'] == TARGET_N else None
    single = None
    if common.can_limit_blas():
        horizon = TARGET_N * SAMPLE_TIME
        model = Model.create(A=A, B=B, Sigma=Sigma, horizon=horizon, w=np.ones(STATE_DIM),
                             sample_time=SAMPLE_TIME)
        with common.blas_threads(1):
            single = {'steps': TARGET_N, 'time_s': common.interleaved(
                {'doubling': lambda: discrete_gramians(chain.A_d, weights, TARGET_N),
                 'sampled_build': lambda: GramianCache(model).sampled(horizon, SAMPLE_TIME)},
                reps, budget=4.0 if quick else 10.0)}
    targets = [
        common.target('speedup', f'speed-up of doubling over the recursion at N = {TARGET_N:.0e}',
                      speedup, TARGET_SPEEDUP, 'x', sense='>=',
                      basis='median of per-repetition ratios'),
        common.target('log_growth', 'log-log slope of doubling time against N (1 = linear)',
                      fit['loglog_slope'], TARGET_SLOPE, '',
                      basis=f'least squares over N = {STEPS[0]:.0e}..{STEPS[-1]:.0e}'),
        common.target('time_1e6', f'discrete Gramians V_N and W_N^M, N = {TARGET_N:.0e} '
                      f'ZOH steps, n = {STATE_DIM}',
                      last['time_s']['doubling']['median'] if last['steps'] == TARGET_N else None,
                      TARGET_TIME, 's', basis='absolute time, this machine and run (median)'),
        common.target('build_1e6', f'the same with the ZOH discretization: full sampled build '
                      f'(GramianCache.sampled), N = {TARGET_N:.0e}',
                      last['time_s']['sampled_build']['median'] if last['steps'] == TARGET_N
                      else None, TARGET_TIME, 's',
                      basis='absolute time, this machine and run (median)'),
        common.target('build_1e6_1thread', 'the same full sampled build, BLAS limited to 1 thread',
                      single['time_s']['sampled_build']['median'] if single else None,
                      TARGET_TIME, 's', basis=common.SINGLE_THREAD_NOTE),
    ]
    reps_note = (common.reps_text([row['reps'] for row in rows], reps)
                 + f' per N (interleaved); recursion up to N = {recursion_max:.0e}')
    record = {
        'title': TITLE, 'quick': quick, 'environment': env,
        'config': {'state_dim': STATE_DIM, 'inputs': INPUTS, 'sample_time': SAMPLE_TIME,
                   'steps': list(STEPS), 'recursion_max': recursion_max,
                   'weights': 'Sigma_d and B_d M_d^+ B_d^T (V_N and W_N^M of Theorem 2)',
                   'recursion': 'both weights stacked in one Python loop'},
        'rows': rows, 'fit': fit, 'targets': targets, 'reps_note': reps_note,
        'single_thread': single, 'single_thread_note': common.SINGLE_THREAD_NOTE,
    }
    record['figures'] = [_plot(rows, fit, single, figures, env, reps_note)]
    return record


def _plot(rows, fit, single, figures, env, reps_note):
    plt = common.pyplot()
    fig, ax = plt.subplots(figsize=(8, 5))
    for key, style, label in (('doubling', 'o-', 'ours: discrete_gramians (doubling)'),
                              ('sampled_build', 's--',
                               'ours: GramianCache.sampled (ZOH + 3 Gramians)'),
                              ('recursion', '^-', 'O(N) recursion')):
        chosen = [row for row in rows if key in row['time_s']]
        steps = np.array([row['steps'] for row in chosen], dtype=float)
        med = np.array([row['time_s'][key]['median'] for row in chosen])
        low = med - np.array([row['time_s'][key]['min'] for row in chosen])
        high = np.array([row['time_s'][key]['max'] for row in chosen]) - med
        ax.errorbar(steps, med, yerr=[low, high], fmt=style, label=label, capsize=3)
    steps = np.array([row['steps'] for row in rows], dtype=float)
    ops = np.array([row['doubling_steps'] for row in rows], dtype=float)
    ax.plot(steps, fit['offset_s'] + fit['per_step_s'] * ops, 'k:', lw=0.8,
            label='fit a + b k(N), k = doubling + increment steps '
                  f"(R^2 = {fit['r2_linear_in_steps']:.2f}); "
                  f"log-log slope {fit['loglog_slope']:.2f}")
    if single:
        for key, color in (('doubling', 'tab:blue'), ('sampled_build', 'tab:orange')):
            ax.plot([single['steps']], [single['time_s'][key]['median']], 'D', color=color,
                    mfc='none', ms=9, label=f'{key}, BLAS 1 thread (diagnostic)')
    return common.save_timing_figure(fig, ax, 'steps N (dt = 1 ms)',
                                     f'Discrete Gramians V_N and W_N^M, n = {STATE_DIM}',
                                     figures, 'horizon_scaling.png', env, reps_note)


def render(section, docs_dir):
    """Markdown lines of this section."""
    lines = [f"Plant n = {section['config']['state_dim']}, m = {section['config']['inputs']}, "
             f"exact ZOH at dt = {section['config']['sample_time'] * 1e3:g} ms. *doubling* is "
             '`discrete_gramians(A_d, [Sigma_d, B_d M_d^+ B_d^T], N)`; *sampled build* is '
             '`GramianCache(model).sampled(T, dt)` on a fresh cache (discretization, effort '
             'factor and three discrete Gramians); *recursion* is the O(N) loop of '
             '`bench/paper_method.py` (both weights stacked in one loop). Speed-ups are per '
             'repetition (interleaved timing), median (min–max); absolute times are for this '
             'machine and run only.', '']
    rows = []
    for row in section['rows']:
        t = row['time_s']
        rows.append([f"{row['steps']:.0e}", row['doubling_steps'],
                     common.fmt_summary(t['doubling']), common.fmt_summary(t['sampled_build']),
                     common.fmt_summary(t.get('recursion')), common.fmt_ratio(row.get('speedup')),
                     common.fmt_value(row.get('agreement')), row['reps']])
    lines += common.md_table(['N', 'doubling/increment steps', 'doubling', 'sampled build',
                              'recursion', 'recursion / doubling', 'relative difference',
                              'reps'], rows)
    single = section.get('single_thread')
    if single:
        timing = single['time_s']
        lines += ['', f"At N = {single['steps']:.0e}, {section['single_thread_note']}: doubling "
                  f"{common.fmt_summary(timing['doubling'])}, sampled build "
                  f"{common.fmt_summary(timing['sampled_build'])}."]
    fit = section['fit']
    lines += ['', f"Growth of the doubling time: log-log slope {fit['loglog_slope']:.3f} "
              '(a linear cost would give 1); the fit t = a + b k(N), with k(N) the number of '
              'doubling and increment steps (log2 N <= k < 2 log2 N), gives '
              f"a = {common.fmt_time(fit['offset_s'])}, "
              f"b = {common.fmt_time(fit['per_step_s'])} per step, "
              f"R^2 = {fit['r2_linear_in_steps']:.3f}."]
    return lines
