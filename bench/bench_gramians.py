"""
Section 1: the continuous Gramians ``V_T`` and ``W_c^M``.

Speed: the engine's factored Gramians ``gramian_factors(A, [L, F], T)`` (the
square-root factors of both Gramians from the factors of Sigma and of
``B M^+ B^T``: Gauss-Legendre on a short base interval, then doubling with QR
compressions; what ``GramianCache`` computes), the dense wrapper
``gramians(A, [Sigma, B M^+ B^T], T)`` and the cache, against

* the paper's method (``bench/paper_method.py``: one block exponential per
  Gramian, then a solve against ``e^{-A^T T}``), and
* the floor: a single ``scipy.linalg.expm`` of the 2n x 2n Van Loan block of
  the same plant, timed in the same run.  It yields ``e^{A T}`` and one
  Gramian (the block of Sigma); the factored Gramians give both ``V_T`` and
  ``W_c^M`` with their row error bounds, so the like-for-like floor of what the
  solver needs, two such exponentials (one per weight), is timed beside it,

on random stable plants with ``||A||_2 T = 10``.

Accuracy: relative errors of both methods on stiff (``||A|| T`` up to 1e4) and
unstable (eigenvalue +2, T = 10) plants against references that do not share
either method: a closed form in the eigenbasis of a normal A, 60-digit mpmath,
or the Lyapunov equation.
"""

import math

import numpy as np
from qeelgs_ros.engine import GramianCache, Model
from qeelgs_ros.engine.control import effort_factor, noise_factor
import qeelgs_ros.engine.gramians as gramians_module
from qeelgs_ros.engine.gramians import gramian_factors, gramians
import scipy.linalg

from . import common
from .paper_method import paper_gramians, van_loan_block

NAME = 'gramians'
TITLE = 'Continuous Gramians V_T and W_c^M'
SIZES = (10, 50, 200, 500)
QUICK_SIZES = (10, 50)
INPUTS = 3
HORIZON = 1.0
NORM_HORIZON = 10.0
#: Target of issue 2: ours within this factor of one 2n x 2n expm at n = TARGET_N.
TARGET_FACTOR = 3.0
TARGET_N = 200
#: A method "keeps accuracy" when its relative error is at most this.
ACCURACY_LIMIT = 1e-8
MP_DIGITS = 60
MP_CHECK_DIGITS = 90


def _reps(n, quick):
    """Return (planned repetitions, time budget [s]) for size n."""
    if quick:
        return 5, 4.0
    return (21, 10.0) if n <= 50 else ((9, 25.0) if n <= 200 else (5, 40.0))


def _doublings(A, horizon):
    """Doublings the engine takes on [0, T] (its own count when it exposes one)."""
    if hasattr(gramians_module, 'doublings'):
        return int(gramians_module.doublings(A, horizon))
    norm = float(np.abs(A).sum(axis=0).max()) * horizon
    base = gramians_module.BASE_NORM
    return int(math.ceil(math.log2(norm / base))) if norm > base else 0


def _single_thread_row(n, reps, budget):
    """Ours, the paper's method and the floor with BLAS limited to one thread (diagnostic)."""
    A, B, Sigma = common.stable_system(n, INPUTS, HORIZON, NORM_HORIZON, seed=n)
    weights = [Sigma, effort_factor(B, Sigma).gram_weight]
    block = van_loan_block(A, Sigma, HORIZON)
    fns = {'ours': lambda: gramians(A, weights, HORIZON),
           'paper': lambda: paper_gramians(A, weights, HORIZON),
           'floor': lambda: scipy.linalg.expm(block)}
    with common.blas_threads(1):
        timing = common.interleaved(fns, reps, budget=budget)
    return {'n': n, 'reps': timing['ours']['reps'], 'time_s': timing,
            'ratio_ours_floor': common.ratio(timing['ours'], timing['floor']),
            'ratio_paper_floor': common.ratio(timing['paper'], timing['floor']),
            'ratio_paper_ours': common.ratio(timing['paper'], timing['ours'])}


def _timing_row(n, reps, budget):
    A, B, Sigma = common.stable_system(n, INPUTS, HORIZON, NORM_HORIZON, seed=n)
    effort = effort_factor(B, Sigma)
    weights = [Sigma, effort.gram_weight]
    factors = [noise_factor(Sigma), effort.root]
    model = Model.create(A=A, B=B, Sigma=Sigma, horizon=HORIZON, w=np.ones(n))
    block = van_loan_block(A, Sigma, HORIZON)
    effort_block = van_loan_block(A, effort.gram_weight, HORIZON)
    fns = {
        'factored': lambda: gramian_factors(A, factors, HORIZON),
        'ours': lambda: gramians(A, weights, HORIZON),
        'ours_cache': lambda: GramianCache(model).horizon(HORIZON),
        'paper': lambda: paper_gramians(A, weights, HORIZON),
        'floor': lambda: scipy.linalg.expm(block),
        'floor_both': lambda: (scipy.linalg.expm(block), scipy.linalg.expm(effort_block)),
    }
    timing = common.interleaved(fns, reps, budget=budget)
    _, (V, W) = gramians(A, weights, HORIZON)
    V_paper, W_paper = paper_gramians(A, weights, HORIZON)
    return {
        'n': n, 'm': INPUTS, 'reps': timing['ours']['reps'], 'reps_planned': reps,
        'budget_s': budget,
        'norm2_horizon': float(np.linalg.norm(A, 2) * HORIZON),
        'norm1_horizon': float(np.abs(A).sum(axis=0).max() * HORIZON),
        'doublings': _doublings(A, HORIZON),
        'time_s': timing,
        'ratio_factored_floor': common.ratio(timing['factored'], timing['floor']),
        'ratio_factored_floor_both': common.ratio(timing['factored'], timing['floor_both']),
        'ratio_ours_floor': common.ratio(timing['ours'], timing['floor']),
        'ratio_ours_cache_floor': common.ratio(timing['ours_cache'], timing['floor']),
        'ratio_paper_floor': common.ratio(timing['paper'], timing['floor']),
        'ratio_paper_ours': common.ratio(timing['paper'], timing['ours']),
        'agreement_paper_vs_ours': max(common.relative_error(V_paper, V),
                                       common.relative_error(W_paper, W)),
    }


# -- references for the accuracy cases -----------------------------------------------------

def _normal_reference(basis, eigenvalues, Q, horizon):
    """
    Exact Gramian of ``A = U diag(lambda) U^T``: ``U (U^T Q U o K) U^T``.

    ``K_ij = T phi((lambda_i + lambda_j) T)`` with ``phi(x) = expm1(x) / x``.
    """
    total = (eigenvalues[:, None] + eigenvalues[None, :]) * horizon
    with np.errstate(divide='ignore', invalid='ignore'):
        kernel = np.where(total == 0.0, 1.0, np.expm1(total) / total) * horizon
    return basis @ ((basis.T @ Q @ basis) * kernel) @ basis.T


def _lyapunov_reference(A, Q, horizon, transition=None):
    """``X - e^{AT} X e^{A^T T}`` with ``A X + X A^T + Q = 0`` (stable A); and the residual."""
    X = scipy.linalg.solve_continuous_lyapunov(A, -Q)
    if transition is None:
        transition = scipy.linalg.expm(A * horizon)
    residual = np.linalg.norm(A @ X + X @ A.T + Q) / (
        2 * np.linalg.norm(A) * np.linalg.norm(X) + np.linalg.norm(Q))
    return X - transition @ X @ transition.T, float(residual)


def _mp_reference(A, Q, horizon, digits):
    """Inverse-free Van Loan ``F22^T F12`` of ``expm([[-A, Q], [0, A^T]] T)`` in mpmath."""
    import mpmath
    n = A.shape[0]
    with mpmath.workdps(digits):
        block = mpmath.zeros(2 * n, 2 * n)
        T = mpmath.mpf(horizon)
        for i in range(n):
            for j in range(n):
                block[i, j] = -mpmath.mpf(float(A[i, j])) * T
                block[i, n + j] = mpmath.mpf(float(Q[i, j])) * T
                block[n + i, n + j] = mpmath.mpf(float(A[j, i])) * T
        exp_block = mpmath.expm(block)
        gram = exp_block[n:, n:].T * exp_block[:n, n:]
        return np.array([[float(gram[i, j]) for j in range(n)] for i in range(n)])


def _weights(n, seed):
    rng = np.random.default_rng(seed)
    B = rng.standard_normal((n, INPUTS))
    half = rng.standard_normal((n, n)) / math.sqrt(n)
    Sigma = np.eye(n) + half @ half.T
    Sigma = 0.5 * (Sigma + Sigma.T)
    return [Sigma, effort_factor(B, Sigma).gram_weight]


def _errors(A, weights, horizon, references):
    _, ours = gramians(A, weights, horizon)
    paper = paper_gramians(A, weights, horizon)
    return {
        'ours_V': common.relative_error(ours[0], references[0]),
        'ours_W': common.relative_error(ours[1], references[1]),
        'paper_V': common.relative_error(paper[0], references[0]),
        'paper_W': common.relative_error(paper[1], references[1]),
    }


def _normal_case(label, eigenvalues, horizon, seed, cross_check):
    n = eigenvalues.size
    basis, _ = np.linalg.qr(np.random.default_rng(seed).standard_normal((n, n)))
    A = basis @ np.diag(eigenvalues) @ basis.T
    A = 0.5 * (A + A.T)
    weights = _weights(n, seed + 1)
    references = [_normal_reference(basis, eigenvalues, Q, horizon) for Q in weights]
    case = {'case': label, 'n': n, 'horizon': horizon,
            'norm2_horizon': float(np.abs(eigenvalues).max() * horizon),
            'max_real_eigenvalue': float(eigenvalues.max()),
            'reference': 'closed form in the orthogonal eigenbasis (normal A)'}
    case.update(_errors(A, weights, horizon, references))
    if cross_check:
        transition = basis @ np.diag(np.exp(eigenvalues * horizon)) @ basis.T
        checks = [_lyapunov_reference(A, Q, horizon, transition) for Q in weights]
        case['reference_check'] = 'Lyapunov equation (scipy.linalg.solve_continuous_lyapunov)'
        case['reference_check_difference'] = max(
            common.relative_error(check[0], ref) for check, ref in zip(checks, references))
    return case


def _nonnormal_matrix(eigenvalues, seed, coupling=0.5):
    n = eigenvalues.size
    rng = np.random.default_rng(seed)
    V = np.eye(n) + coupling * rng.standard_normal((n, n)) / math.sqrt(n)
    return V @ np.diag(eigenvalues) @ np.linalg.inv(V), float(np.linalg.cond(V))


def _mp_case(label, eigenvalues, horizon, seed):
    A, cond = _nonnormal_matrix(eigenvalues, seed)
    weights = _weights(A.shape[0], seed + 1)
    references = [_mp_reference(A, Q, horizon, MP_DIGITS) for Q in weights]
    checks = [_mp_reference(A, Q, horizon, MP_CHECK_DIGITS) for Q in weights]
    case = {'case': label, 'n': A.shape[0], 'horizon': horizon,
            'norm2_horizon': float(np.linalg.norm(A, 2) * horizon),
            'max_real_eigenvalue': float(eigenvalues.max()), 'eigenvector_condition': cond,
            'reference': f'mpmath, {MP_DIGITS} digits (inverse-free Van Loan)',
            'reference_check': f'mpmath, {MP_CHECK_DIGITS} digits',
            'reference_check_difference': max(
                common.relative_error(c, r) for c, r in zip(checks, references))}
    case.update(_errors(A, weights, horizon, references))
    return case


def _lyapunov_case(label, eigenvalues, horizon, norm_horizon, seed):
    A, cond = _nonnormal_matrix(eigenvalues, seed, coupling=0.3)
    A *= norm_horizon / (np.linalg.norm(A, 2) * horizon)
    weights = _weights(A.shape[0], seed + 1)
    pairs = [_lyapunov_reference(A, Q, horizon) for Q in weights]
    case = {'case': label, 'n': A.shape[0], 'horizon': horizon,
            'norm2_horizon': float(np.linalg.norm(A, 2) * horizon),
            'max_real_eigenvalue': float(np.linalg.eigvals(A).real.max()),
            'eigenvector_condition': cond,
            'reference': 'Lyapunov equation: X - e^{AT} X e^{A^T T}',
            'reference_residual': max(pair[1] for pair in pairs)}
    case.update(_errors(A, weights, horizon, [pair[0] for pair in pairs]))
    return case


def accuracy_cases():
    """Relative errors of ours and the paper's method on stable, stiff and unstable plants."""
    cases = []
    n = 10
    for norm_horizon in (1e1, 1e2, 1e3, 1e4):
        eigenvalues = -np.logspace(0.0, math.log10(norm_horizon), n) / HORIZON
        label = f'stable, normal, ‖A‖T = {norm_horizon:.0e}'
        cases.append(_normal_case(label, eigenvalues, HORIZON, seed=int(norm_horizon) % 97,
                                  cross_check=True))
    cases.append(_lyapunov_case('stiff, non-normal, ‖A‖T = 1e+03',
                                -np.logspace(1.5, 3.0, 6), HORIZON, 1e3, seed=5))
    unstable = np.concatenate([[2.0], -np.linspace(0.5, 5.0, n - 1)])
    cases.append(_normal_case('unstable (eig +2), normal, T = 10', unstable, 10.0, seed=11,
                              cross_check=False))
    cases.append(_mp_case('unstable (eig +2), non-normal, T = 10',
                          np.array([2.0, -1.0, -2.0, -3.0, -4.0, -5.0]), 10.0, seed=13))
    return cases


def _finite(x):
    return isinstance(x, float) and math.isfinite(x)


def _worst(values):
    """Largest error; non-finite errors win."""
    worst = 0.0
    for value in values:
        if not _finite(value):
            return value
        worst = max(worst, value)
    return worst


def run(quick=False, figures=None):
    """Run the section; returns the JSON-able record (see ``docs/benchmarks.md``)."""
    figures = figures or common.DEFAULT_FIGURES
    env = common.environment()
    sizes = QUICK_SIZES if quick else SIZES
    rows = [_timing_row(n, *_reps(n, quick)) for n in sizes]
    single = []
    if common.can_limit_blas():
        single = [_single_thread_row(n, 3 if quick else 9, 3.0 if quick else 10.0)
                  for n in sizes]
    cases = accuracy_cases()
    at_target = next((row for row in rows if row['n'] == TARGET_N), None)
    ours_worst = _worst([case[key] for case in cases for key in ('ours_V', 'ours_W')])
    paper_lost = [case['case'] for case in cases
                  if not all(_finite(case[key]) and case[key] <= ACCURACY_LIMIT
                             for key in ('paper_V', 'paper_W'))]
    targets = [
        common.target('factored_vs_floor_n10', 'factored / one 2n x 2n expm at n = 10',
                      next((row['ratio_factored_floor']['median'] for row in rows
                            if row['n'] == 10), None), 3.0, 'x',
                      basis='median of per-repetition ratios'),
        common.target('factored_vs_floor_n50', 'factored / one 2n x 2n expm at n >= 50 (worst)',
                      max((row['ratio_factored_floor']['median'] for row in rows
                           if row['n'] >= 50), default=None), 1.5, 'x',
                      basis='largest median of per-repetition ratios over n >= 50'),
        common.target('ours_vs_floor', f'dense / one 2n x 2n expm at n = {TARGET_N}',
                      at_target['ratio_ours_floor']['median'] if at_target else None,
                      TARGET_FACTOR, 'x', basis='median of per-repetition ratios'),
        common.target('ours_vs_floor_1thread', 'the same, BLAS limited to 1 thread',
                      next((row['ratio_ours_floor']['median'] for row in single
                            if row['n'] == TARGET_N), None),
                      TARGET_FACTOR, 'x', basis=common.SINGLE_THREAD_NOTE),
        common.target('ours_accuracy', 'worst relative error of ours over the accuracy cases',
                      ours_worst if _finite(ours_worst) else math.inf, ACCURACY_LIMIT, '',
                      basis='max over V_T and W_c^M, all cases'),
    ]
    reps_note = ', '.join(f"n={row['n']}: {row['reps']}" for row in rows) + ' repetitions'
    if any(row['reps'] < row['reps_planned'] for row in rows):
        reps_note += ' (fewer than planned where the time budget of a row ran out)'
    record = {
        'title': TITLE, 'quick': quick, 'environment': env,
        'config': {'sizes': list(sizes), 'inputs': INPUTS, 'horizon': HORIZON,
                   'norm2_horizon': NORM_HORIZON, 'accuracy_limit': ACCURACY_LIMIT,
                   'system': 'common.stable_system(n, 3, T=1, ‖A‖₂T=10, seed=n)'},
        'timing': rows, 'timing_single_thread': single, 'single_thread_note':
        common.SINGLE_THREAD_NOTE, 'accuracy': cases, 'paper_method_lost_accuracy_in': paper_lost,
        'targets': targets, 'reps_note': reps_note,
    }
    record['figures'] = [_plot_timing(rows, single, figures, env, reps_note),
                         _plot_accuracy(cases, figures, env)]
    return record


# -- figures -------------------------------------------------------------------------------

def _plot_timing(rows, single, figures, env, reps_note):
    plt = common.pyplot()
    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 4.6))
    sizes = [row['n'] for row in rows]
    labels = {'factored': 'ours, factored: gramian_factors(A, [L, F], T)',
              'ours': 'ours, dense: gramians(A, [Sigma, B M+ B^T], T)',
              'ours_cache': 'ours: GramianCache(model).horizon(T)',
              'paper': "paper's method (2 expm + 2 solves)",
              'floor': 'floor: one expm of the 2n x 2n block'}
    for key, style in (('factored', 'D-'), ('ours', 'o-'), ('ours_cache', 's--'), ('paper', '^-'),
                       ('floor', 'k.:')):
        if any(key not in row['time_s'] for row in rows):
            continue
        med = np.array([row['time_s'][key]['median'] for row in rows])
        low = med - np.array([row['time_s'][key]['min'] for row in rows])
        high = np.array([row['time_s'][key]['max'] for row in rows]) - med
        left.errorbar(sizes, med * 1e3, yerr=[low * 1e3, high * 1e3], fmt=style,
                      label=labels[key], capsize=3)
    left.set_yscale('log')
    left.set_xlabel('state dimension n')
    left.set_ylabel('time per call [ms] (median, min-max)')
    left.set_title('V_T and W_c^M together, ‖A‖₂T = 10')
    left.legend(fontsize=7)
    for key, style, label in (('ratio_factored_floor', 'D-', 'factored / floor'),
                              ('ratio_ours_floor', 'o-', 'dense / floor'),
                              ('ratio_paper_floor', '^-', "paper's / floor")):
        if any(key not in row for row in rows):
            continue
        med = np.array([row[key]['median'] for row in rows])
        low = med - np.array([row[key]['min'] for row in rows])
        high = np.array([row[key]['max'] for row in rows]) - med
        right.errorbar(sizes, med, yerr=[low, high], fmt=style, label=label, capsize=3)
    if single:
        med = np.array([row['ratio_ours_floor']['median'] for row in single])
        low = med - np.array([row['ratio_ours_floor']['min'] for row in single])
        high = np.array([row['ratio_ours_floor']['max'] for row in single]) - med
        right.errorbar([row['n'] for row in single], med, yerr=[low, high], fmt='o:',
                       color='tab:blue', mfc='none', capsize=3,
                       label='ours / floor, BLAS 1 thread (diagnostic)')
    right.axhline(TARGET_FACTOR, color='r', lw=0.8, ls='--', label=f'target {TARGET_FACTOR:g}x')
    for axis in (left, right):
        axis.set_xscale('log')
        axis.set_xticks(sizes)
        axis.set_xticklabels([str(n) for n in sizes])
        axis.minorticks_off()
    right.set_yscale('log')
    right.set_xlabel('state dimension n')
    right.set_ylabel('ratio to the floor (per repetition; median, min-max)')
    right.legend(fontsize=7)
    return common.save_figure(fig, figures, 'gramians_time.png', env, reps_note)


def _plot_accuracy(cases, figures, env):
    plt = common.pyplot()
    fig, ax = plt.subplots(figsize=(10, 5.2))
    keys = ('ours_V', 'ours_W', 'paper_V', 'paper_W')
    labels = ('ours V_T', 'ours W_c^M', "paper's V_T", "paper's W_c^M")
    colors = ('tab:blue', 'tab:cyan', 'tab:red', 'tab:orange')
    width = 0.2
    ceiling = 1e3
    for k, (key, label, color) in enumerate(zip(keys, labels, colors)):
        for i, case in enumerate(cases):
            value = case[key]
            x = i + (k - 1.5) * width
            if _finite(value):
                ax.bar(x, max(value, 1e-17), width, color=color, label=label if i == 0 else None,
                       bottom=1e-17)
            else:
                ax.bar(x, ceiling, width, color='none', edgecolor=color, hatch='//',
                       label=label if i == 0 else None, bottom=1e-17)
                ax.text(x, ceiling * 2, str(value), ha='center', fontsize=6, rotation=90)
    ax.axhline(ACCURACY_LIMIT, color='k', lw=0.8, ls='--',
               label=f'accuracy limit {ACCURACY_LIMIT:g}')
    ax.set_yscale('log')
    ax.set_ylim(1e-17, 1e12)
    ax.set_xticks(range(len(cases)))
    ax.set_xticklabels([case['case'].replace(', ', '\n') for case in cases], fontsize=7)
    ax.set_ylabel('relative error (Frobenius); hatched = inf / nan')
    ax.set_title("Accuracy on stiff and unstable plants: ours vs the paper's method")
    ax.legend(fontsize=7, ncol=3, loc='upper left')
    return common.save_figure(fig, figures, 'gramians_accuracy.png', env,
                              'deterministic (no repetitions)')


# -- docs ----------------------------------------------------------------------------------

def render(section, docs_dir):
    """Markdown lines of this section for ``docs/benchmarks.md``."""
    cfg = section['config']
    lines = ['Both Gramians of one plant at once, on random stable plants with '
             f"‖A‖₂T = {cfg['norm2_horizon']:g} (m = {cfg['inputs']}, T = {cfg['horizon']:g} s). "
             '*floor* is one `scipy.linalg.expm` of the '
             '2n x 2n Van Loan block of the same plant (e^{AT} and one Gramian); *floor, both* '
             'two of them, one per weight, the like-for-like floor of V_T and W_c^M that the '
             "solver needs; *paper's method* is the re-implementation "
             'in `bench/paper_method.py` (one expm per Gramian, then a solve against '
             'e^{-A^T T}). Ratios are per repetition (interleaved timing), median (min–max); '
             'absolute times are listed beside them for this machine and run only.', '']
    rows = []
    for row in section['timing']:
        t = row['time_s']
        factored = t.get('factored')
        rows.append([row['n'], row['doublings'],
                     common.fmt_summary(factored) if factored else '–',
                     common.fmt_summary(t['ours']),
                     common.fmt_summary(t['ours_cache']), common.fmt_summary(t['paper']),
                     common.fmt_summary(t['floor']),
                     common.fmt_summary(t['floor_both']) if 'floor_both' in t else '–',
                     (common.fmt_ratio(row['ratio_factored_floor'])
                      if 'ratio_factored_floor' in row else '–'),
                     (common.fmt_ratio(row['ratio_factored_floor_both'])
                      if 'ratio_factored_floor_both' in row else '–'),
                     common.fmt_ratio(row['ratio_ours_floor']),
                     common.fmt_ratio(row['ratio_paper_floor']),
                     common.fmt_ratio(row['ratio_paper_ours']), row['reps']])
    lines += common.md_table(['n', 'doublings', 'factored', 'dense', 'GramianCache', "paper's",
                              'floor (1 expm)', 'floor, both (2 expm)', 'factored / floor',
                              'factored / floor, both', 'dense / floor',
                              "paper's / floor", "paper's / dense", 'reps'], rows)
    single = section.get('timing_single_thread') or []
    if single:
        lines += ['', f"The same timings, {section['single_thread_note']}:", '']
        lines += common.md_table(
            ['n', 'ours', "paper's", 'floor (1 expm)', 'ours / floor', "paper's / floor",
             "paper's / ours", 'reps'],
            [[row['n'], common.fmt_summary(row['time_s']['ours']),
              common.fmt_summary(row['time_s']['paper']),
              common.fmt_summary(row['time_s']['floor']),
              common.fmt_ratio(row['ratio_ours_floor']),
              common.fmt_ratio(row['ratio_paper_floor']),
              common.fmt_ratio(row['ratio_paper_ours']), row['reps']] for row in single])
    agreement = max(row['agreement_paper_vs_ours'] for row in section['timing'])
    lines += ['', "On these timing plants the paper's method and ours agree to "
              f'{common.fmt_value(agreement)} (largest relative difference of V_T or W_c^M).']
    lines += ['', 'Accuracy (relative Frobenius error against the reference named in each row; '
              '`inf` / `nan`: the result overflowed):', '']
    rows = []
    for case in section['accuracy']:
        check = case.get('reference_check_difference', case.get('reference_residual'))
        check_name = ('reference cross-check' if 'reference_check_difference' in case
                      else 'Lyapunov residual')
        rows.append([case['case'], case['n'], common.fmt_value(case['norm2_horizon']),
                     common.fmt_value(case['ours_V']), common.fmt_value(case['ours_W']),
                     common.fmt_value(case['paper_V']), common.fmt_value(case['paper_W']),
                     case['reference'], f'{check_name}: {common.fmt_value(check)}'])
    lines += common.md_table(['case', 'n', '‖A‖₂T', 'ours V_T', 'ours W_c^M', "paper's V_T",
                              "paper's W_c^M", 'reference', 'reference check'], rows)
    lost = section.get('paper_method_lost_accuracy_in') or []
    lines += ['', f"Cases where the paper's method has an error above "
              f"{section['config']['accuracy_limit']:g} or a non-finite result: "
              f"{len(lost)} of {len(section['accuracy'])}"
              + (f" ({'; '.join(lost)})." if lost else '.')]
    return lines
