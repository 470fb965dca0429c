"""
Section 3: cached queries (E_min, R_T^2, probability at a budget) and a trade-off sweep.

Per-query cost with the Gramians of the horizon already cached, for a new
event normal w on every query, n = 2 .. 200; beside it the bare O(n^2)
arithmetic (``w^T W w / w^T V w`` with numpy) timed in the same run.

Sweep: 100 horizons x 100 target probabilities = 10^4 (p1, T) points of the
drone altitude example (ERRATA item 1), once on a cold cache (100 Gramian
computations included) and once with every horizon cached.
"""

import numpy as np
from qeelgs_ros.engine import GramianCache, Model, Solver

from . import common

NAME = 'queries'
TITLE = 'Queries: cached E_min, R_T^2, probability; trade-off sweep'
SIZES = (2, 5, 10, 20, 50, 100, 200)
INPUTS = 3
HORIZON = 1.0
TARGET_TIME = 50e-6
TARGET_MAX_N = 20
P1 = 0.9
BUDGET = 1.0
SWEEP_HORIZONS = 100
SWEEP_PROBABILITIES = 100
DRONE_P0 = 0.7
#: E_min of the drone example at T = 1 s, p0 = 0.7, p1 = 0.9 (ERRATA item 1).
DRONE_E_MIN = 1.1465554336


def _query_row(n, batches, batch_size, budget):
    A, B, Sigma = common.stable_system(n, min(INPUTS, n), HORIZON, 10.0, seed=100 + n)
    model = Model.create(A=A, B=B, Sigma=Sigma, horizon=HORIZON, w=np.ones(n))
    solver = Solver(model).warm()
    grams = solver.cache.horizon(HORIZON)
    V, W = grams.V, grams.W
    directions = list(np.random.default_rng(n).standard_normal((batch_size, n)))

    def e_min():
        for w in directions:
            solver.min_energy(p1=P1, w=w)

    def r2():
        for w in directions:
            solver.snr(w=w)

    def probability():
        for w in directions:
            solver.probability_at_energy(BUDGET, w=w)

    def floor():
        for w in directions:
            float(w @ W @ w) / float(w @ V @ w)

    fns = {'e_min': e_min, 'r2': r2, 'probability': probability, 'floor': floor}
    timing = common.interleaved(fns, batches, numbers=dict.fromkeys(fns, 1), budget=budget)
    per_query = {}
    for name, summary in timing.items():
        per_query[name] = common.summarize([s / batch_size for s in summary['samples']])
    return {'n': n, 'm': min(INPUTS, n), 'batches': timing['e_min']['reps'],
            'batches_planned': batches, 'batch_size': batch_size, 'budget_s': budget,
            'time_per_query_s': per_query,
            'ratio_e_min_floor': common.ratio(per_query['e_min'], per_query['floor'])}


def _drone():
    return Model.create(A=[[0.0, 1.0], [0.0, 0.0]], B=[[0.0], [1.0]], Sigma=0.25 * np.eye(2),
                        horizon=1.0, w=[1.0, 0.0])


def _sweep_grid():
    horizons = np.geomspace(0.1, 10.0, SWEEP_HORIZONS)
    probabilities = np.linspace(0.705, 0.995, SWEEP_PROBABILITIES)
    return horizons, probabilities


def _sweep(solver, horizons, probabilities, out=None):
    for i, horizon in enumerate(horizons):
        horizon = float(horizon)
        for j, p1 in enumerate(probabilities):
            result = solver.min_energy(p1=float(p1), p0=DRONE_P0, horizon=horizon)
            if out is not None:
                out[0][i, j] = result.e_min
                out[1][i] = result.r2


def _sweep_record(reps, budget):
    model = _drone()
    horizons, probabilities = _sweep_grid()
    size = 2 * SWEEP_HORIZONS
    warm = Solver(model, GramianCache(model, size=size))
    energies = np.empty((horizons.size, probabilities.size))
    r2 = np.empty(horizons.size)
    _sweep(warm, horizons, probabilities, (energies, r2))
    fns = {'cold': lambda: _sweep(Solver(model, GramianCache(model, size=size)), horizons,
                                  probabilities),
           'warm': lambda: _sweep(warm, horizons, probabilities)}
    timing = common.interleaved(fns, reps, numbers={'cold': 1, 'warm': 1}, budget=budget,
                                min_reps=2)
    points = horizons.size * probabilities.size
    closed_form = horizons ** 2 / (3.0 + horizons ** 2)
    check = Solver(model).min_energy(p1=0.9, p0=DRONE_P0, horizon=1.0).e_min
    return {
        'points': points, 'horizons': horizons.size, 'probabilities': probabilities.size,
        'horizon_range_s': [float(horizons[0]), float(horizons[-1])],
        'p1_range': [float(probabilities[0]), float(probabilities[-1])], 'p0': DRONE_P0,
        'reps': timing['cold']['reps'], 'reps_planned': reps, 'time_s': timing,
        'time_per_point_s': {key: common.summarize([s / points for s in value['samples']])
                             for key, value in timing.items()},
        'ratio_cold_warm': common.ratio(timing['cold'], timing['warm']),
        'r2_max_relative_error_vs_closed_form': float(np.max(np.abs(r2 / closed_form - 1.0))),
        'e_min_T1_p09': check,
        'e_min_T1_p09_relative_error_vs_errata': abs(check / DRONE_E_MIN - 1.0),
        '_grid': (horizons, probabilities, energies),
    }


def run(quick=False, figures=None):
    """Run the section; returns the JSON-able record."""
    figures = figures or common.DEFAULT_FIGURES
    env = common.environment()
    batches, batch_size = (7, 100) if quick else (21, 200)
    rows = [_query_row(n, batches, batch_size, 1.0 if quick else 5.0) for n in SIZES]
    sweep = _sweep_record(2 if quick else 5, 3.0 if quick else 15.0)
    grid = sweep.pop('_grid')
    small = [row['time_per_query_s']['e_min']['median'] for row in rows
             if row['n'] <= TARGET_MAX_N]
    targets = [
        common.target('e_min_query', f'cached E_min query, worst n <= {TARGET_MAX_N}',
                      max(small) if small else None, TARGET_TIME, 's',
                      basis='absolute time, this machine and run (median over batches)'),
        common.target('drone_check', 'drone example E_min(T=1, p1=0.9) vs ERRATA 1.1465554336',
                      sweep['e_min_T1_p09_relative_error_vs_errata'], 1e-9, '',
                      basis='relative difference (correctness, not speed)'),
    ]
    reps_note = (common.reps_text([row['batches'] for row in rows], batches, 'batches')
                 + f' of {batch_size} queries per n (interleaved); sweep '
                 + common.reps_text([sweep['reps']], sweep['reps_planned']))
    record = {
        'title': TITLE, 'quick': quick, 'environment': env,
        'config': {'sizes': list(SIZES), 'inputs': INPUTS, 'horizon': HORIZON, 'p1': P1,
                   'budget': BUDGET, 'batches': batches, 'batch_size': batch_size,
                   'query': 'a different random w on every query'},
        'rows': rows, 'sweep': sweep, 'targets': targets, 'reps_note': reps_note,
    }
    record['figures'] = [_plot_queries(rows, figures, env, reps_note),
                         _plot_tradeoff(grid, figures, env, sweep)]
    return record


def _plot_queries(rows, figures, env, reps_note):
    plt = common.pyplot()
    fig, ax = plt.subplots(figsize=(8, 5))
    sizes = [row['n'] for row in rows]
    for key, style, label in (('e_min', 'o-', 'solver.min_energy (E_min)'),
                              ('r2', 's-', 'solver.snr (R_T^2)'),
                              ('probability', '^-', 'solver.probability_at_energy'),
                              ('floor', 'k.:', 'bare numpy w^T W w / w^T V w')):
        med = np.array([row['time_per_query_s'][key]['median'] for row in rows]) * 1e6
        low = med - np.array([row['time_per_query_s'][key]['min'] for row in rows]) * 1e6
        high = np.array([row['time_per_query_s'][key]['max'] for row in rows]) * 1e6 - med
        ax.errorbar(sizes, med, yerr=[low, high], fmt=style, label=label, capsize=3)
    ax.hlines(TARGET_TIME * 1e6, sizes[0], TARGET_MAX_N, colors='r', linestyles='--', lw=0.8,
              label=f'target {TARGET_TIME * 1e6:g} µs (E_min, n <= {TARGET_MAX_N})')
    ax.set_xscale('log')
    ax.set_yscale('log')
    ax.set_xticks(sizes)
    ax.set_xticklabels([str(n) for n in sizes])
    ax.minorticks_off()
    top = max(row['time_per_query_s'][key]['max'] for row in rows
              for key in ('e_min', 'r2', 'probability', 'floor')) * 1e6
    ax.set_ylim(top=max(top, TARGET_TIME * 1e6) * 8)
    ax.set_xlabel('state dimension n')
    ax.set_ylabel('time per query [µs] (median, min-max over batches)')
    ax.set_title('Cached queries, a new w on every query')
    ax.legend(fontsize=7, loc='upper left', ncol=2)
    return common.save_figure(fig, figures, 'queries_time.png', env, reps_note)


def _plot_tradeoff(grid, figures, env, sweep):
    plt = common.pyplot()
    horizons, probabilities, energies = grid
    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 4.6))
    for T in (0.1, 0.3, 1.0, 3.0, 10.0):
        i = int(np.argmin(np.abs(np.log(horizons / T))))
        left.plot(probabilities, energies[i], label=f'T = {horizons[i]:.2g} s')
    left.set_yscale('log')
    left.set_xlabel('target probability p1 (baseline p0 = 0.7)')
    left.set_ylabel('E_min (dimensionless, KL)')
    left.set_title('Drone altitude gate: energy to move p0 -> p1')
    left.legend(fontsize=7)
    mesh = right.pcolormesh(probabilities, horizons, np.log10(energies), shading='auto')
    right.set_yscale('log')
    right.set_xlabel('target probability p1')
    right.set_ylabel('horizon T [s]')
    right.set_title(f"log10 E_min over {sweep['points']} (p1, T) points")
    fig.colorbar(mesh, ax=right)
    note = (f"sweep: cold {common.fmt_summary(sweep['time_s']['cold'])}, "
            f"cached {common.fmt_summary(sweep['time_s']['warm'])}, "
            f"{sweep['reps']} repetitions")
    return common.save_figure(fig, figures, 'tradeoff_sweep.png', env, note)


def render(section, docs_dir):
    """Markdown lines of this section."""
    cfg = section['config']
    lines = [f"Random stable plants (m = min(3, n), T = {cfg['horizon']:g} s), Gramians of the "
             'horizon cached; every query uses a different random w. *floor* is the bare '
             'numpy arithmetic `w @ W @ w / (w @ V @ w)` on the cached matrices, timed in the '
             f"same run. Per-query times are batch time / {cfg['batch_size']}, median (min–max) "
             'over the batches (their number is on the repetitions line); they are absolute '
             'times on this machine and run, listed beside the ratio to the floor.', '']
    rows = []
    for row in section['rows']:
        t = row['time_per_query_s']
        rows.append([row['n'], common.fmt_summary(t['e_min']), common.fmt_summary(t['r2']),
                     common.fmt_summary(t['probability']), common.fmt_summary(t['floor']),
                     common.fmt_ratio(row['ratio_e_min_floor'])])
    lines += common.md_table(['n', 'E_min', 'R_T^2', 'probability at budget', 'floor',
                              'E_min / floor'], rows)
    sweep = section['sweep']
    lines += ['', 'Trade-off sweep, drone altitude example (A = [[0,1],[0,0]], B = [0,1]^T, '
              f"Sigma = 0.25 I, w = e1, p0 = {sweep['p0']}): {sweep['horizons']} horizons "
              f"({sweep['horizon_range_s'][0]:g}–{sweep['horizon_range_s'][1]:g} s, log-spaced) "
              f"x {sweep['probabilities']} values of p1 ({sweep['p1_range'][0]:g}–"
              f"{sweep['p1_range'][1]:g}) = {sweep['points']} points, "
              f"{sweep['reps']} repetitions.", '']
    rows = []
    for key, label in (('cold', 'cold cache (includes 100 Gramian computations)'),
                       ('warm', 'every horizon cached')):
        rows.append([label, common.fmt_summary(sweep['time_s'][key]),
                     common.fmt_summary(sweep['time_per_point_s'][key])])
    lines += common.md_table(['sweep', 'total', 'per point'], rows)
    lines += ['', f"Cold / cached: {common.fmt_ratio(sweep['ratio_cold_warm'])}. Check against "
              'the closed form R_T^2 = T^2 / (3 + T^2): largest relative error '
              f"{common.fmt_value(sweep['r2_max_relative_error_vs_closed_form'])}; "
              f"E_min(T = 1, p1 = 0.9) = {sweep['e_min_T1_p09']:.10f}."]
    return lines
