"""
Section 4: plan generation ``Solver.plan(...)`` (optimal ZOH sequence), n = 10, m = 3.

Timed with the Gramians of (T, dt) already cached, and separately as the
first call on a fresh solver (horizon Gramians, ZOH discretization, the
sampled Gramians and the sequence).  Beside them, a naive Python loop that
computes the same sequence ``U_k = lambda K (A_d^T)^{N-1-k} w`` with its
energy and realized shift one step at a time; it runs on fewer steps where a
full run would take long, and its time is then scaled linearly to N (the
loop's cost is linear in N), which the record says.
"""

import numpy as np
from qeelgs_ros.engine import Model, Solver

from . import common

NAME = 'trajectories'
TITLE = 'Trajectories: optimal ZOH plan generation'
STATE_DIM = 10
INPUTS = 3
HORIZON = 1.0
STEPS = (10**3, 10**4, 10**5, 10**6)
QUICK_STEPS = (10**3, 10**4, 10**5)
TARGET_N = 10**5
TARGET_TIME = 30e-3
P1 = 0.9
#: Largest number of steps the naive loop runs (full, quick); beyond, its time is scaled.
NAIVE_MAX = (10**5, 10**4)


def _model(steps):
    A, B, Sigma = common.stable_system(STATE_DIM, INPUTS, HORIZON, 10.0, seed=4)
    return Model.create(A=A, B=B, Sigma=Sigma, horizon=HORIZON, w=np.ones(STATE_DIM),
                        threshold=0.0, sample_time=HORIZON / steps)


def naive_plan(A_d, B_d, gain, weight, w, scale, steps):
    """
    Compute the engine's sequence one step at a time in Python.

    ``g <- A_d^T g`` from ``g = w`` backwards; ``U_k = scale * gain @ g_k``.

    Returns
    -------
    u : ndarray, shape (steps, m)
    energy : float
    shift : float

    """
    u = np.empty((steps, gain.shape[0]))
    transposed = A_d.T
    costate = np.array(w, dtype=float)
    energy = 0.0
    shift = 0.0
    for k in range(steps - 1, -1, -1):
        command = scale * (gain @ costate)
        u[k] = command
        energy += 0.5 * float(command @ weight @ command)
        shift += float(costate @ (B_d @ command))
        costate = transposed @ costate
    return u, energy, shift


def _row(steps, quick, reps, budget):
    model = _model(steps)
    solver = Solver(model).warm()
    sampled = solver.cache.sampled(model.horizon, model.sample_time)
    plan = solver.plan(p1=P1)
    w = model.w
    scale = plan.target_shift / float(w @ sampled.W_zoh @ w)
    weight = model.sample_time * solver.cache.effort.weight
    naive_steps = min(steps, NAIVE_MAX[1 if quick else 0])
    args = (sampled.chain.A_d, sampled.chain.B_d, sampled.gain_zoh, weight, w, scale,
            naive_steps)
    fns = {'cached': lambda: solver.plan(p1=P1),
           'discrete_cached': lambda: solver.plan(p1=P1, mode='discrete'),
           'first_call': lambda: Solver(model).plan(p1=P1),
           'naive': lambda: naive_plan(*args)}
    timing = common.interleaved(fns, reps, numbers={'naive': 1}, budget=budget)
    # The naive loop's last naive_steps commands are the plan's tail (both seeded with w).
    u_naive, energy_naive, _ = naive_plan(*args)
    tail = plan.u[-naive_steps:]
    factor = steps / naive_steps
    scaled = common.summarize([s * factor for s in timing['naive']['samples']])
    row = {'steps': steps, 'sample_time_s': model.sample_time, 'reps': timing['cached']['reps'],
           'reps_planned': reps, 'budget_s': budget, 'time_s': timing,
           'naive': {'steps': naive_steps, 'scaled_to_N': factor != 1.0, 'scale_factor': factor,
                     'time_scaled_s': scaled},
           'agreement_u': float(np.abs(u_naive - tail).max() / np.abs(tail).max()),
           'energy_relative_error': abs(plan.energy / plan.e_min - 1.0),
           'shift_relative_error': abs(plan.shift / plan.target_shift - 1.0),
           'speedup_vs_naive': common.ratio(scaled, timing['cached']),
           'ratio_first_call_cached': common.ratio(timing['first_call'], timing['cached'])}
    if factor == 1.0:
        row['agreement_energy'] = abs(energy_naive / plan.energy - 1.0)
    return row


def run(quick=False, figures=None):
    """Run the section; returns the JSON-able record."""
    figures = figures or common.DEFAULT_FIGURES
    env = common.environment()
    steps_list = QUICK_STEPS if quick else STEPS
    reps = 5 if quick else 11
    rows = [_row(steps, quick, reps, 4.0 if quick else 15.0) for steps in steps_list]
    at_target = next(row for row in rows if row['steps'] == TARGET_N)
    single = None
    if common.can_limit_blas():
        model = _model(TARGET_N)
        solver = Solver(model).warm()
        with common.blas_threads(1):
            single = {'steps': TARGET_N, 'time_s': common.interleaved(
                {'cached': lambda: solver.plan(p1=P1),
                 'first_call': lambda: Solver(model).plan(p1=P1)},
                reps, budget=4.0 if quick else 10.0)}
    targets = [
        common.target('plan_cached', f'Solver.plan, Gramians cached, N = {TARGET_N:.0e}, '
                      f'n = {STATE_DIM}, m = {INPUTS}', at_target['time_s']['cached']['median'],
                      TARGET_TIME, 's', basis='absolute time, this machine and run (median)'),
        common.target('plan_cached_1thread', 'the same, BLAS limited to 1 thread',
                      single['time_s']['cached']['median'] if single else None, TARGET_TIME,
                      's', basis=common.SINGLE_THREAD_NOTE),
        common.target('plan_accuracy', 'plan energy vs closed-form E_min, worst over N',
                      max(row['energy_relative_error'] for row in rows), 1e-9, '',
                      basis='relative difference (correctness, not speed)'),
    ]
    naive_max = NAIVE_MAX[1 if quick else 0]
    reps_note = (common.reps_text([row['reps'] for row in rows], reps)
                 + f' (interleaved); naive loop on at most {naive_max:.0e} steps')
    record = {
        'title': TITLE, 'quick': quick, 'environment': env,
        'config': {'state_dim': STATE_DIM, 'inputs': INPUTS, 'horizon': HORIZON,
                   'steps': list(steps_list), 'p1': P1, 'mode': 'zoh (also discrete, cached)'},
        'rows': rows, 'targets': targets, 'reps_note': reps_note,
        'single_thread': single, 'single_thread_note': common.SINGLE_THREAD_NOTE,
    }
    record['figures'] = [_plot(rows, single, figures, env, reps_note)]
    return record


def _plot(rows, single, figures, env, reps_note):
    plt = common.pyplot()
    fig, ax = plt.subplots(figsize=(8, 5))
    steps = np.array([row['steps'] for row in rows], dtype=float)
    for key, style, label in (('cached', 'o-', 'Solver.plan, Gramians cached (zoh)'),
                              ('discrete_cached', 'd-', 'Solver.plan, cached (discrete metric)'),
                              ('first_call', 's--', 'Solver.plan, first call (fresh solver)')):
        med = np.array([row['time_s'][key]['median'] for row in rows])
        low = med - np.array([row['time_s'][key]['min'] for row in rows])
        high = np.array([row['time_s'][key]['max'] for row in rows]) - med
        ax.errorbar(steps, med, yerr=[low, high], fmt=style, label=label, capsize=3)
    measured = [row for row in rows if not row['naive']['scaled_to_N']]
    scaled = [row for row in rows if row['naive']['scaled_to_N']]
    if measured:
        ax.plot([row['steps'] for row in measured],
                [row['time_s']['naive']['median'] for row in measured], '^-', color='tab:red',
                label='naive Python loop (measured)')
    if scaled:
        ax.plot([row['steps'] for row in scaled],
                [row['naive']['time_scaled_s']['median'] for row in scaled], '^:',
                color='tab:red', mfc='none', label='naive loop, scaled from fewer steps')
    if single:
        for key, color in (('cached', 'tab:blue'), ('first_call', 'tab:green')):
            ax.plot([single['steps']], [single['time_s'][key]['median']], 'D', color=color,
                    mfc='none', ms=9, label=f'plan {key}, BLAS 1 thread (diagnostic)')
    ax.axhline(TARGET_TIME, color='r', lw=0.8, ls='--',
               label=f'target {TARGET_TIME * 1e3:g} ms at N = {TARGET_N:.0e} (cached)')
    return common.save_timing_figure(fig, ax, 'steps N',
                                     f'Optimal ZOH plan, n = {STATE_DIM}, m = {INPUTS}',
                                     figures, 'trajectories_plan.png', env, reps_note)


def render(section, docs_dir):
    """Markdown lines of this section."""
    cfg = section['config']
    lines = [f"`Solver.plan(p1={cfg['p1']:g})` on a random stable plant (n = {cfg['state_dim']}, "
             f"m = {cfg['inputs']}, T = {cfg['horizon']:g} s, dt = T / N). *cached*: Gramians "
             'of (T, dt) already computed; *first call*: a fresh solver each time (horizon '
             'Gramians, ZOH discretization, sampled Gramians and the sequence). *naive*: a '
             'Python loop computing the same sequence one step at a time; where it ran on fewer '
             'steps than N its time is scaled linearly to N (marked). Speed-up = naive / cached '
             'plan, per repetition. Absolute times are for this machine and run only.', '']
    rows = []
    for row in section['rows']:
        t = row['time_s']
        naive = row['naive']
        naive_text = common.fmt_summary(naive['time_scaled_s'])
        if naive['scaled_to_N']:
            naive_text += f" (scaled ×{naive['scale_factor']:g} from {naive['steps']:.0e} steps)"
        speed = row['speedup_vs_naive']
        rows.append([f"{row['steps']:.0e}", common.fmt_summary(t['cached']),
                     common.fmt_summary(t['discrete_cached']), common.fmt_summary(t['first_call']),
                     common.fmt_ratio(row['ratio_first_call_cached']), naive_text,
                     common.fmt_ratio(speed), common.fmt_value(row['agreement_u']),
                     common.fmt_value(row['energy_relative_error'])])
    lines += common.md_table(['N', 'plan (cached)', 'plan, discrete metric (cached)',
                              'plan (first call)', 'first / cached', 'naive loop',
                              'naive / cached plan', 'max rel. diff. of u (naive vs plan)',
                              'energy vs E_min'], rows)
    single = section.get('single_thread')
    if single:
        lines += ['', f"At N = {single['steps']:.0e}, {section['single_thread_note']}: "
                  'plan (cached) '
                  f"{common.fmt_summary(single['time_s']['cached'])}, plan (first call) "
                  f"{common.fmt_summary(single['time_s']['first_call'])}."]
    return lines
