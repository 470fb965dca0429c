"""
Sweep the numerical edge cases of the engine and print what held.

The long run of ``test/engine/test_numerical_edges.py`` (its ``slow`` test,
options in ``--edge-args``)::

    python tools/edge_cases.py            # full sweep (a few minutes)
    python tools/edge_cases.py --quick    # fewer sizes and seeds (well under a minute)

Each row is one class of hostile input (the classes of that test module, with
more sizes and seeds).  Every case is answered by the engine and checked
against an independent reference of the test module (passed to :func:`main`:
50-digit mpmath Kronecker-Lyapunov, scipy's Lyapunov solver, the eigenbasis
closed form, the O(N) recursion, dense pseudo-inverses, 50-digit
quantiles, closed forms), with the tolerance stated there.

Columns: cases run; the largest relative error against the reference, the
tolerance of that case, and the largest ratio error / tolerance over the row
(above 1 means wrong); refusals (a ModelError, or ``feasible: false`` with
a reason) by reason code, the codes listed under the table; NaN/inf: returned
numbers that are not finite where a finite answer is due (must be 0); wrong:
cases whose error exceeds the tolerance, or that were answered where a
refusal is due, or refused where an answer is due; seconds.

The row ``(alt. method)`` measures scipy's Lyapunov route, not the engine, on
the strongly non-normal plants: it shows how much accuracy double precision
affords there.  The exit status is 1 when any engine row has a NaN/inf or a
wrong answer, else 0.
"""

import argparse
from collections import Counter
import math
import re
import sys
import time
import warnings

from mpmath import mp
import numpy as np
from qeelgs_ros.engine import Model, ModelError, Solver
from qeelgs_ros.engine.control import M_RANK_RTOL
from qeelgs_ros.engine.solver import ACCURACY_RTOL

#: The module of the references and tolerances (``test_numerical_edges``), set by :func:`main`.
ref = None


class Case:
    """The outcome of one case: error and tolerance, or a refusal; non-finite numbers."""

    def __init__(self, error=None, tolerance=None, refused=None, nonfinite=0, wrong=False):
        self.error = math.inf if error is not None and error != error else error
        self.tolerance = tolerance
        self.refused = refused
        self.nonfinite = nonfinite
        self.wrong = wrong or (self.error is not None and not self.error <= tolerance)


def nonfinite_numbers(record, allow=()):
    """Count float fields of a result record that are NaN or infinite (bar ``allow``)."""
    count = 0
    for key, value in record.__dict__.items():
        if isinstance(value, float) and key not in allow and not math.isfinite(value):
            count += 1
        if isinstance(value, np.ndarray) and not np.isfinite(value).all():
            count += 1
    return count


def energy_nonfinite(result):
    """Non-finite numbers of an EnergyResult where finite ones are due."""
    allow = ('e_min', 'beta', 'e_min_zoh', 'e_min_discrete')
    count = nonfinite_numbers(result, allow)
    if result.feasible and not (math.isfinite(result.e_min) and math.isfinite(result.beta)):
        count += 1
    for value in (result.e_min_zoh, result.e_min_discrete):
        if value is not None and math.isnan(value):
            count += 1
    return count


def reason_of(error):
    """Return a refusal's text with its numbers replaced by '#', to group alike refusals."""
    return re.sub(r'-?\d[\d.]*(e[-+]?\d+)?', '#', str(error))


def quiet(call):
    """Run ``call`` with floating-point warnings silenced (overflow is being tested)."""
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', RuntimeWarning)
        with np.errstate(all='ignore'):
            return call()


def worst(*errors):
    """Largest of several relative errors (NaN counts as infinite)."""
    return max(math.inf if e != e else e for e in errors)


def check_plans(case, solver, p0):
    """Add the zoh and discrete plans for p1 = 0.9 from ``p0`` to ``case`` (energy and shift)."""
    for mode in ('zoh', 'discrete'):
        plan = solver.plan(p1=0.9, p0=p0, mode=mode)
        plan_error = worst(ref.rel(plan.energy, plan.e_min),
                           ref.rel(plan.shift, plan.target_shift))
        case.nonfinite += nonfinite_numbers(plan)
        case.wrong = case.wrong or not plan_error <= ref.TOLERANCE['plan']


def gram_case(plant, V, W, tolerance, p0=0.2, sample_time=None, refusal_ok=False):
    """
    Engine Gramians, forms and e_min against reference V and W.

    A ``tolerance`` of None is the engine's own ``rel_error_estimate`` (at least
    ``TOLERANCE['rank']``): the case then checks the estimate.
    """
    try:
        solver = quiet(lambda: ref.solver_of(plant, sample_time=sample_time))
        result = quiet(lambda: solver.min_energy(p1=0.9, p0=p0))
    except ModelError as error:
        return Case(refused=reason_of(error), wrong=not refusal_ok)
    grams = solver.cache.horizon(plant['horizon'])
    w = plant['w']
    expected = ref.reference_answer(plant, V, W, p0=p0)
    error = worst(ref.rel_fro(grams.V, V), ref.rel_fro(grams.W, W), ref.rel_form(w, grams.V, V),
                  ref.rel_form(w, grams.W, W), ref.rel(result.e_min, expected['e_min']))
    if tolerance is None:
        tolerance = max(ref.TOLERANCE['rank'], result.rel_error_estimate)
    return Case(error, tolerance, nonfinite=energy_nonfinite(result))


# -- classes -----------------------------------------------------------------------------

def stiff_cases(quick):
    seeds = range(2 if quick else 5)
    for kind in ('normal', 'non-normal'):
        for norm_horizon in (1e2, 1e3, 1e4):
            for seed in seeds:
                plant = ref.stiff_plant(norm_horizon, kind, seed=seed)
                V = ref.mp_gramian(plant['A'], plant['Sigma'], plant['horizon'])
                W = ref.mp_gramian(plant['A'], ref.mp_gram_weight(plant['B'], plant['Sigma']),
                                   plant['horizon'])
                yield kind, gram_case(plant, V, W,
                                      ref.stiff_tolerance(plant['A'], plant['horizon']))


def strongly_non_normal_plant(n, off, seed, norm_horizon=1e4):
    rng = np.random.default_rng(seed)
    U = ref.orthogonal(rng, n)
    core = np.diag(-np.logspace(-1, 2, n)) + off * np.triu(rng.standard_normal((n, n)), 1)
    A = U @ core @ U.T
    horizon = norm_horizon / float(np.abs(A).sum(axis=0).max())
    return {'A': A, 'B': rng.standard_normal((n, 2)), 'Sigma': ref.spd(rng, n)[0],
            'horizon': horizon, 'w': rng.standard_normal(n)}


def non_normal_cases(quick):
    configs = [(4, 100.0)] if quick else [(4, 100.0), (4, 300.0), (8, 3.0), (8, 10.0)]
    for n, off in configs:
        for seed in range(2 if quick else 3):
            plant = strongly_non_normal_plant(n, off, seed)
            V = ref.mp_gramian(plant['A'], plant['Sigma'], plant['horizon'])
            W = ref.mp_gramian(plant['A'], ref.mp_gram_weight(plant['B'], plant['Sigma']),
                               plant['horizon'])
            yield f'n={n}', gram_case(plant, V, W,
                                      ref.stiff_tolerance(plant['A'], plant['horizon']))


def lyapunov_route_cases(quick):
    """Measure scipy's Lyapunov route on the strongly non-normal plants against 50 digits."""
    configs = [(4, 100.0)] if quick else [(4, 100.0), (4, 300.0), (8, 3.0), (8, 10.0)]
    for n, off in configs:
        for seed in range(2 if quick else 3):
            plant = strongly_non_normal_plant(n, off, seed)
            A, Sigma, horizon = plant['A'], plant['Sigma'], plant['horizon']
            exact = ref.mp_gramian(A, Sigma, horizon)
            error = ref.rel_fro(ref.lyapunov_gramian(A, Sigma, horizon), exact)
            yield f'n={n}', Case(error, ref.stiff_tolerance(A, horizon))


def stiff_large_cases(quick):
    for seed in range(1 if quick else 3):
        plant = strongly_non_normal_plant(30, 0.3, seed)
        V = ref.lyapunov_gramian(plant['A'], plant['Sigma'], plant['horizon'])
        W = ref.lyapunov_gramian(plant['A'], ref.dense_gram_weight(plant['B'], plant['Sigma']),
                                 plant['horizon'])
        yield 'n=30', gram_case(plant, V, W, ref.stiff_tolerance(plant['A'], plant['horizon']))


def unstable_cases(quick):
    rates = (0.5, 2.0) if quick else (0.5, 1.0, 2.0)
    for rate in rates:
        for horizon in (1.0, 5.0, 10.0):
            for seed in range(1 if quick else 3):
                plant = ref.unstable_plant(rate, horizon, seed=seed)
                V = ref.mp_gramian(plant['A'], plant['Sigma'], horizon)
                W = ref.mp_gramian(plant['A'], ref.mp_gram_weight(plant['B'], plant['Sigma']),
                                   horizon)
                yield f'rate {rate:g}', gram_case(plant, V, W, ref.TOLERANCE['unstable'],
                                                  p0=None)


def overflow_cases(quick):
    """Plants whose Gramians (or e^{AT}) leave the double range: a refusal is due."""
    # T = 10: V = expm1(20 lambda) / (2 lambda) exceeds 1.8e308 from lambda = 35.71 on.
    rates = (36.0, 40.0, 100.0) if quick else (35.75, 36.0, 40.0, 100.0, 1000.0, 1e6)
    for rate in rates:
        for n in (1, 3):
            A = np.diag([rate] + [-1.0] * (n - 1))
            A[0, -1] += 1.0 if n > 1 else 0.0
            model = Model.create(A=A, B=np.ones((n, 1)), Sigma=np.eye(n), horizon=10.0,
                                 w=np.ones(n), sample_time=1.0)
            solver = Solver(model)
            for call in (solver.snr, lambda: solver.min_energy(p1=0.9),
                         lambda: solver.probability_at_energy(1.0),
                         lambda: solver.plan(p1=0.9)):
                try:
                    answer = quiet(call)
                except ModelError as error:
                    # e^{AT} itself overflows from lambda T = 709.8 on: the horizon must be
                    # named; below, the Gramians alone overflow (horizon or Sigma).
                    fields = ('horizon',) if rate * 10.0 > 709.8 else ('horizon', 'system.Sigma')
                    named = error.field in fields and '10.0' in error.reason
                    yield 'refusal due', Case(refused=reason_of(error), wrong=not named)
                else:
                    yield 'refusal due', Case(nonfinite=nonfinite_numbers(answer), wrong=True)


def edge_of_range_cases(quick):
    """Scalar plants with V = expm1(2 lambda T) / (2 lambda) up to 1.6e306: exact answers due."""
    for rate in (10.0, 20.0, 30.0, 35.0, 35.4):
        solver = ref.solver_of({'A': [[rate]], 'B': [[1.0]], 'Sigma': [[1.0]], 'horizon': 10.0,
                                'w': [1.0]})
        try:
            result = quiet(lambda: solver.min_energy(p1=0.9))
        except ModelError as error:
            yield 'lambda T <= 354', Case(refused=reason_of(error), wrong=True)
            continue
        with mp.workdps(ref.DPS):
            exact = float(mp.expm1(20 * rate) / (2 * rate))
        error = worst(ref.rel(result.w_v_w, exact), ref.rel(result.r2, 1.0))
        yield 'lambda T <= 354', Case(error, ref.TOLERANCE['unstable'],
                                      nonfinite=energy_nonfinite(result))


def rank_cases(quick):
    for rank in (1, 2):
        for seed in range(2 if quick else 6):
            plant = ref.singular_weight_plant(rank, seed=seed)
            exact = ref.mp_gram_weight(plant['B'], plant['Sigma'])
            V = ref.mp_gramian(plant['A'], plant['Sigma'], plant['horizon'])
            W = ref.mp_gramian(plant['A'], exact, plant['horizon'])
            case = gram_case(plant, V, W, ref.TOLERANCE['rank'], p0=0.3, sample_time=0.05)
            solver = ref.solver_of(plant, sample_time=0.05)
            effort = solver.cache.effort
            case.error = worst(case.error, ref.rel_fro(effort.gram_weight, ref.to_float(exact)))
            case.wrong = case.wrong or effort.rank != rank or not case.error <= case.tolerance
            check_plans(case, solver, p0=0.3)
            yield f'rank {rank}', case


def near_singular_weight_cases(quick):
    """
    B = [b, b + delta |b| u]: W_c depends only on range(B), whatever the noise.

    Rank 2 unless the columns agree to the rank cut of B itself (``max(n, m)
    eps`` relative), where B counts as its first column.  Close to the cut the
    subspace is ill-conditioned: answered within the engine's own error
    estimate, or refused with it.
    """
    rng = np.random.default_rng(5)
    plant = ref.singular_weight_plant(1, m=1, seed=3)
    b = plant['B'][:, 0]
    u = rng.standard_normal(b.size)
    for delta in (1e-3, 1e-7, 1e-11, 1e-17):
        B = np.column_stack([b, b + delta * np.linalg.norm(b) * u])
        local = dict(plant, B=B)
        solver = ref.solver_of(local)
        singular = np.linalg.svd(B, compute_uv=False)
        rank = 2 if singular[-1] > max(B.shape) * M_RANK_RTOL * singular[0] else 1
        if solver.cache.effort.rank != rank:
            yield 'rank decision', Case(wrong=True)
            continue
        exact = ref.mp_gram_weight(B[:, :rank], local['Sigma'])
        V = ref.mp_gramian(local['A'], local['Sigma'], local['horizon'])
        W = ref.mp_gramian(local['A'], exact, local['horizon'])
        near_cut = singular[-1] < 1e-8 * singular[0]
        yield f'rank {rank}', gram_case(local, V, W, None, p0=0.3, refusal_ok=near_cut)


def conditioned_cases(quick, conditions):
    for condition in conditions:
        for seed in range(2 if quick else 5):
            plant, weakest = ref.conditioned_plant(condition, seed=seed)
            V = ref.mp_gramian(plant['A'], plant['Sigma'], plant['horizon'])
            W = ref.mp_gramian(plant['A'], ref.mp_gram_weight(plant['B'], plant['Sigma']),
                               plant['horizon'])
            tolerance = ref.sigma_w_tolerance(condition)
            yield f'{condition:.0e}', gram_case(plant, V, W, tolerance, p0=0.4)
            # Sigma's weakest direction: answered to the bound, or refused with a reason.
            yield f'{condition:.0e}', gram_case(dict(plant, w=weakest), V, W, tolerance, p0=0.4,
                                                refusal_ok=True)


def large_cases(quick):
    for seed in range(1 if quick else 2):
        plant, _ = ref.large_plant(200, seed=seed)
        dt = plant['horizon'] / 100
        V = ref.lyapunov_gramian(plant['A'], plant['Sigma'], plant['horizon'])
        W = ref.lyapunov_gramian(plant['A'], ref.dense_gram_weight(plant['B'], plant['Sigma']),
                                 plant['horizon'])
        case = gram_case(plant, V, W, ref.TOLERANCE['large'], p0=0.1, sample_time=dt)
        solver = ref.solver_of(plant, sample_time=dt)
        sampled = solver.cache.sampled(plant['horizon'], dt)
        case.error = worst(case.error, ref.rel_fro(sampled.V_N, V))
        case.wrong = case.wrong or not case.error <= case.tolerance
        yield 'n=200', case
    if not quick:
        plant, basis = ref.large_plant(500, kind='normal')
        V = ref.eigenbasis_gramian(basis['U'], basis['rates'], plant['Sigma'], plant['horizon'])
        W = ref.eigenbasis_gramian(basis['U'], basis['rates'],
                                   ref.dense_gram_weight(plant['B'], plant['Sigma']),
                                   plant['horizon'])
        yield 'n=500', gram_case(plant, V, W, ref.TOLERANCE['large'], p0=0.1)


def reach_cases(quick):
    """
    Directions around the reach floor, and the unreachable one (factor 0).

    An answer is due above the floor; below it an answer within its own error
    estimate, or a refusal; the unreachable direction is refused.
    """
    above = (1.001, 1.01, 10.0, 1e3)
    below = (0.999, 0.99, 0.5)
    for rotate in (False, True):
        for factor in above + below + (0.0,):
            plant, exact = ref.nearly_unreachable(factor, rotate)
            solver = ref.solver_of(plant, sample_time=0.05)
            result = solver.min_energy(p1=0.9, p0=0.5)
            nonfinite = energy_nonfinite(result)
            if factor == 0.0:
                yield 'unreachable', Case(refused=reason_of(result.reason) if not result.feasible
                                          else None, nonfinite=nonfinite,
                                          wrong=result.feasible or result.e_min != math.inf)
                continue
            label = 'just above' if factor in above else 'just below'
            if not result.feasible and factor in below:
                yield label, Case(refused=reason_of(result.reason), nonfinite=nonfinite)
                continue
            r2 = exact['w_wc_w'] / exact['w_v_w']
            with mp.workdps(ref.DPS):
                expected = ref.mp_energy(ref.mp_quantile(p=0.9), r2)
            tolerance = max(ACCURACY_RTOL, result.rel_error_estimate) if factor in below \
                else ACCURACY_RTOL
            yield label, Case(ref.rel(result.e_min, expected), tolerance, nonfinite=nonfinite,
                              wrong=not result.feasible)


def scale_cases(quick):
    plant = ref.scale_plant()
    base = ref.solver_of(plant).min_energy(p1=0.9, p0=0.2)
    keys = ('e_min', 'r2', 'e_min_zoh', 'e_min_discrete')
    exponents = range(-300, 301, 100 if quick else 25)

    def compare(label, changes):
        try:
            result = quiet(lambda: ref.solver_of(plant, **changes).min_energy(p1=0.9, p0=0.2))
        except ModelError as error:
            return label, Case(refused=reason_of(error))
        except Exception as error:
            return label, Case(refused=f'CRASH {type(error).__name__}: {error}', wrong=True)
        error = worst(*(ref.rel(getattr(result, key), getattr(base, key)) for key in keys))
        return label, Case(error, ref.TOLERANCE['scale'], nonfinite=energy_nonfinite(result))

    for k in exponents:
        yield compare('Sigma * 10^k', {'Sigma': plant['Sigma'] * 10.0 ** k})
    for k in range(-6, 7, 3 if quick else 1):
        c = 10.0 ** k
        yield compare('A c, T / c', {'A': plant['A'] * c, 'Sigma': plant['Sigma'] * c,
                                     'horizon': plant['horizon'] / c,
                                     'sample_time': plant['sample_time'] / c})
    for k in exponents:
        if k <= 150:
            yield compare('w * 10^k, k <= 150', {'w': plant['w'] * 10.0 ** k})


def huge_direction_cases(quick):
    """|w| > 1e154: w^T V w is beyond the range; the same answer or a refusal naming w."""
    plant = ref.scale_plant()
    base = ref.solver_of(plant).min_energy(p1=0.9, p0=0.2)
    for k in range(155, 301, 50 if quick else 5):
        try:
            result = quiet(lambda: ref.solver_of(plant, w=plant['w'] * 10.0 ** k)
                           .min_energy(p1=0.9, p0=0.2))
        except ModelError as error:
            yield 'w * 10^k, k > 154', Case(refused=reason_of(error),
                                            wrong=error.field not in ('w', 'event.w'))
            continue
        yield 'w * 10^k, k > 154', Case(ref.rel(result.e_min, base.e_min), ref.TOLERANCE['scale'],
                                        nonfinite=energy_nonfinite(result))


def input_scale_cases(quick):
    plant = ref.scale_plant()
    base = ref.solver_of(plant).min_energy(p1=0.9, p0=0.2)
    for k in range(-300, 301, 100 if quick else 25):
        try:
            result = quiet(lambda: ref.solver_of(plant, B=plant['B'] * 10.0 ** k)
                           .min_energy(p1=0.9, p0=0.2))
        except ModelError as error:
            yield 'B * 10^k', Case(refused=reason_of(error))
            continue
        except Exception as error:
            yield 'B * 10^k', Case(refused=f'CRASH {type(error).__name__}: {error}', wrong=True)
            continue
        error = worst(*(ref.rel(getattr(result, key), getattr(base, key))
                        for key in ('e_min', 'e_min_zoh', 'e_min_discrete')))
        yield 'B * 10^k', Case(error, 1e-10, nonfinite=energy_nonfinite(result))


def probability_queries(quick):
    queries = list(ref.TAIL_QUERIES)
    tiny = list(ref.TINY_GAP_QUERIES)
    depths = (1e-3, 1e-30, 1e-100, 1e-200, 1e-280) if quick else \
        (0.4, 1e-3, 1e-10, 1e-30, 1e-100, 1e-200, 1e-250, 1e-280, 1e-290)
    for p in depths:
        queries += [{'p1': p}, {'q1': p}, {'p1': 0.9, 'p0': p}, {'q1': p, 'q0': 0.3}]
        for gap in (1e-12, 1e-9, 1e-6, 1e-3):
            tiny += [{'p1': p, 'p0': p * (1 + gap)}, {'q1': p * (1 + gap), 'q0': p}]
    return queries, tiny


def probability_cases(quick, deep):
    """Tails and tiny gaps on the drone (R^2 = 1/4); ``deep``: phi(z0) below 1e-290."""
    solver = Solver(Model.create(**ref.drone()))
    queries, tiny = probability_queries(quick)
    if deep:
        queries = []
        tiny = [{'p1': p, 'p0': p * (1 + gap)} for p in (1e-295, 1e-300, 1e-305)
                for gap in (1e-9, 1e-7, 1e-5)]
    for query in queries + tiny:
        result = solver.min_energy(**query)
        gap = ref.reference_gap(query)
        tolerance = ref.TOLERANCE['tiny_gap'] if query in tiny else ref.TOLERANCE['probability']
        error = worst(ref.rel(result.z_gap, float(gap)),
                      ref.rel(result.e_min, ref.mp_energy(gap, 0.25)) / 2)
        yield 'tiny gap' if query in tiny else 'tail', Case(error, tolerance,
                                                            nonfinite=energy_nonfinite(result))


def tail_cdf_cases(quick):
    solver = Solver(Model.create(**ref.drone()))
    for energy in (1.0, 10.0, 100.0, 1e3, 2e3, 5e3, 1e4, 1e300):
        for p0 in (0.7, 1e-100):
            result = solver.probability_at_energy(energy, p0=p0)
            with mp.workdps(ref.DPS):
                shift = mp.sqrt(2 * mp.mpf(energy) / 4)
                z0 = ref.mp_quantile(p=p0)
                tolerance = ref.tail_cdf_tolerance(float(abs(z0) + shift))
                errors = []
                for value, exact in ((result.q1_max, mp.ncdf(-(z0 + shift))),
                                     (result.p1_min, mp.ncdf(z0 - shift))):
                    if exact < mp.mpf(2) ** -1022:
                        # Subnormal or zero: the absolute error must stay below 2^-1074.
                        errors.append(0.0 if abs(value - float(exact)) <= 2.0 ** -1074 else 1.0)
                    else:
                        errors.append(ref.rel(value, float(exact)))
            yield 'p1_max, p1_min', Case(worst(*errors), tolerance,
                                         nonfinite=nonfinite_numbers(result))


def step_cases(quick):
    offsets = (0.0, 1e-12, 1e-10, 5e-10, 9.9e-10)
    for rate in (-1.0, 2.0):
        for sign in (1, -1):
            for offset in offsets:
                horizon, steps = 10.0, 10
                dt = horizon / steps * (1 + sign * offset)
                plant = {'A': [[rate, 1.0], [0.0, -0.5]], 'B': [[0.0], [1.0]],
                         'Sigma': np.diag([1.0, 2.0]), 'horizon': horizon, 'w': [1.0, 0.3]}
                solver = ref.solver_of(plant, sample_time=dt)
                result = solver.min_energy(p1=0.9, p0=0.3)
                sampled = solver.cache.sampled(horizon, dt)
                # The chain uses T / N, within STEP_RTOL of the given dt, so V_N is V_T.
                A_d, _, Sigma_d = ref.mp_chain(np.asarray(plant['A']), np.asarray(plant['B']),
                                               plant['Sigma'], horizon / steps)
                error = ref.rel_fro(sampled.V_N, ref.recursion_gramian(A_d, Sigma_d, steps))
                drift = ref.rel_fro(sampled.V_N, solver.cache.horizon(horizon).V)
                yield 'accepted', Case(error, ref.TOLERANCE['sampled'],
                                       nonfinite=energy_nonfinite(result),
                                       wrong=not drift <= 1e-12)
            for offset in (1.01e-9, 2e-9, 1e-6):
                dt = 1.0 * (1 + sign * offset)
                try:
                    Model.create(**ref.drone(), sample_time=dt / 10)
                except ModelError as error:
                    yield 'beyond 1e-9', Case(refused=reason_of(error),
                                              wrong=error.field != 'sample_time')
                else:
                    yield 'beyond 1e-9', Case(wrong=True)


def tiny_dt_cases(quick):
    sigma2, M, T = 0.25, 4.0, 1.0
    counts = (10 ** 4, 10 ** 6) if quick else (10 ** 4, 10 ** 5, 10 ** 6, 10 ** 7)
    gap = ref.mp_quantile(p=0.9) - ref.mp_quantile(p=0.7)
    for steps in counts:
        dt = T / steps
        solver = Solver(Model.create(**ref.drone(), sample_time=dt))
        result = solver.min_energy(p1=0.9, p0=0.7)
        sampled = solver.cache.sampled(T, dt)
        V_T = sigma2 * np.array([[T + T ** 3 / 3, T ** 2 / 2], [T ** 2 / 2, T]])
        w_zoh = (T ** 3 / 3 - T * dt ** 2 / 12) / M
        errors = [ref.rel_fro(sampled.V_N, V_T), ref.rel(float(sampled.W_zoh[0, 0]), w_zoh),
                  ref.rel(result.e_min_zoh, ref.mp_energy(gap, w_zoh / (sigma2 * 4 / 3)))]
        case = Case(worst(*errors), ref.TOLERANCE['tiny_dt'], nonfinite=energy_nonfinite(result))
        if steps <= 10 ** 6 or not quick:
            check_plans(case, solver, p0=0.7)
        yield f'N={steps:.0e}', case


def recursion_cases(quick):
    for seed in range(2 if quick else 5):
        for steps in ((100, 1000) if quick else (10, 100, 1000, 3000)):
            rng = np.random.default_rng(100 + seed)
            n, horizon = 3, 3.0
            A = rng.standard_normal((n, n)) * 0.7
            B = rng.standard_normal((n, 2))
            Sigma = ref.spd(rng, n, condition=1e3)[0]
            dt = horizon / steps
            solver = ref.solver_of({'A': A, 'B': B, 'Sigma': Sigma, 'horizon': horizon,
                                    'w': rng.standard_normal(n), 'sample_time': dt})
            sampled = solver.cache.sampled(horizon, dt)
            A_d, B_d, Sigma_d = ref.mp_chain(A, B, Sigma, dt)
            M = B.T @ np.linalg.solve(Sigma, B)
            q_zoh = B_d @ np.linalg.pinv(M) @ B_d.T / dt
            references = (ref.recursion_gramian(A_d, Sigma_d, steps),
                          ref.recursion_gramian(A_d, 0.5 * (q_zoh + q_zoh.T), steps),
                          ref.recursion_gramian(A_d, ref.dense_gram_weight(B_d, Sigma_d), steps))
            error = worst(*(ref.rel_fro(value, reference) for value, reference in zip(
                (sampled.V_N, sampled.W_zoh, sampled.W_discrete), references)))
            result = solver.min_energy(p1=0.9)
            yield f'N<={steps}', Case(error, ref.TOLERANCE['sampled'],
                                      nonfinite=energy_nonfinite(result))


def random_plant(rng):
    """Draw a plant from the distribution of the hypothesis property test, with numpy."""
    n = int(rng.integers(1, 5))
    m = int(rng.integers(1, 4))
    A = rng.standard_normal((n, n)) * 10.0 ** rng.uniform(-2, 3)
    A = A + rng.uniform(-3, 2) * 10.0 ** rng.uniform(-2, 2) * np.eye(n)
    rank = int(rng.integers(1, min(n, m) + 1))
    B = (rng.integers(-3, 4, (n, rank)) @ rng.integers(-2, 3, (rank, m))).astype(float)
    if not B.any():
        B[0, 0] = 1.0
    B = B * 10.0 ** rng.uniform(-3, 3)
    Sigma = ref.spd(rng, n, condition=10.0 ** rng.uniform(0, 14),
                    scale=10.0 ** rng.uniform(-8, 8))[0]
    horizon = 10.0 ** rng.uniform(-2, 1.3)
    steps = None if rng.random() < 0.3 else int(rng.integers(1, 501))
    P0 = None
    if rng.random() < 0.5:
        L = rng.standard_normal((n, n))
        P0 = L @ L.T * 10.0 ** rng.uniform(-3, 3)
    return {'A': A, 'B': B, 'Sigma': Sigma, 'horizon': horizon, 'w': rng.standard_normal(n),
            'x0': rng.standard_normal(n) * 10.0 ** rng.uniform(-3, 3), 'P0': P0,
            'threshold': rng.uniform(-10, 10),
            'sample_time': None if steps is None else horizon / steps}


def random_cases(quick):
    rng = np.random.default_rng(2024)
    for _ in range(300 if quick else 3000):
        plant = random_plant(rng)
        tail = rng.random() < 0.5
        p1 = float(10.0 ** -rng.uniform(3, 300)) if tail else float(rng.uniform(1e-3, 1 - 1e-3))
        try:
            refused = ref.check_every_answer(plant, p1, bool(rng.random() < 0.5),
                                             rng.uniform(-3, 3),
                                             'zoh' if rng.random() < 0.5 else 'discrete')
        except AssertionError as error:
            yield 'n<=4, m<=3', Case(refused=f'VIOLATION {error}'[:200], wrong=True, nonfinite=1)
            continue
        yield 'n<=4, m<=3', Case(refused=reason_of(refused) if refused else None)


# -- regressions: scale, overflow and initial-covariance cases --------------------------

def unstable_direction_scale_cases(quick):
    """w^T V w = 1.4e302 |w|^2: the exact R^2 = 1, or a refusal naming w once |w| >= 15."""
    for scale in (1e-100, 1.0, 10.0, 1e2, 1e4, 1e8):
        solver = ref.solver_of({'A': [[35.0]], 'B': [[1.0]], 'Sigma': [[1.0]], 'horizon': 10.0,
                                'w': [scale]})
        try:
            result = quiet(lambda: solver.min_energy(p1=0.9))
        except ModelError as error:
            yield 'A=35, T=10', Case(refused=reason_of(error),
                                     wrong=scale <= 10.0 or error.field not in ('w', 'event.w'))
            continue
        yield 'A=35, T=10', Case(ref.rel(result.r2, 1.0), 1e-12,
                                 nonfinite=energy_nonfinite(result))


def unstable_initial_covariance_cases(quick):
    """w^T e^{AT} P0 e^{A^T T} w beyond the range: the answer, or a refusal naming P0 or T."""
    for scale in (1e-10, 1.0, 1e4, 1e10):
        plant = {'A': [[35.0]], 'B': [[1.0]], 'Sigma': [[1.0]], 'horizon': 10.0, 'w': [1.0],
                 'P0': [[scale]]}
        with mp.workdps(ref.DPS):
            V = mp.expm1(700) / 70
            r2 = float(V / (V + mp.e ** 700 * mp.mpf(scale)))
        try:
            result = quiet(lambda: ref.solver_of(plant).min_energy(p1=0.9))
        except ModelError as error:
            named = error.field in ('horizon', 'initial_state.P0')
            yield 'A=35, T=10, P0', Case(refused=reason_of(error), wrong=not named)
            continue
        yield 'A=35, T=10, P0', Case(ref.rel(result.r2, r2), 1e-12,
                                     nonfinite=energy_nonfinite(result))


def huge_budget_cases(quick):
    """probability_at_energy: z_shift = sqrt(2 E R^2) must stay finite when it is."""
    for energy, R, r2 in ((1e300, None, 0.25), (1e307, None, 0.25), (1e308, None, 0.25),
                          (1.7e308, None, 0.25), (1.0, [[1e-300]], 1e300),
                          (1e10, [[1e-300]], 1e300), (1e-300, [[1e300]], 1e-300)):
        result = Solver(Model.create(**ref.drone(), R=R)).probability_at_energy(energy)
        with mp.workdps(ref.DPS):
            exact = float(mp.sqrt(2 * mp.mpf(energy) * mp.mpf(r2)))
        yield 'E R^2 up to 1e310', Case(ref.rel(result.z_shift, exact), 1e-14,
                                        nonfinite=nonfinite_numbers(result))


def far_baseline_cases(quick):
    """min_energy: e_min = gap^2 / (2 R^2) with gap^2 beyond the range but e_min within."""
    for offset, R in ((1e100, [[1e-100]]), (1e150, [[1e-250]]), (1e160, [[1e-300]]),
                      (1e200, [[1e-300]])):
        plant = {**ref.drone(), 'R': R, 'x0': [-offset, 0.0]}
        result = Solver(Model.create(**plant)).min_energy(p1=0.9)
        with mp.workdps(ref.DPS):
            r2 = mp.mpf(1) / (3 * mp.mpf(R[0][0])) / (mp.mpf('0.25') * 4 / 3)
            gap = ref.mp_quantile(p=0.9) + mp.mpf(offset) * mp.sqrt(3)
            exact = gap ** 2 / (2 * r2)
        if exact > mp.mpf('1.7e308'):
            # Beyond the range: inf is the correctly rounded answer.
            yield 'x0 = -1e100..-1e200', Case(wrong=result.e_min != math.inf)
            continue
        yield 'x0 = -1e100..-1e200', Case(ref.rel(result.e_min, float(exact)), 1e-12,
                                          nonfinite=energy_nonfinite(result))


def negative_snr_cases(quick):
    """Unreachable directions: every SNR (continuous, zoh, discrete, plan) is >= 0."""
    for seed in range(3 if quick else 20):
        plant, _ = ref.nearly_unreachable(0.0, rotate=False)
        Q = ref.orthogonal(np.random.default_rng(seed), 3)
        plant = dict(plant, A=Q @ plant['A'] @ Q.T, B=Q @ plant['B'],
                     Sigma=Q @ plant['Sigma'] @ Q.T, w=Q @ plant['w'])
        plant['Sigma'] = 0.5 * (plant['Sigma'] + plant['Sigma'].T)
        solver = ref.solver_of(plant, sample_time=0.05)
        snr = solver.snr()
        plan = solver.plan(p1=0.5, p0=0.5)
        negative = min(snr.r2_zoh, snr.r2_discrete, plan.r2) < 0.0
        yield 'unreachable w', Case(refused=reason_of(snr.reason), wrong=negative)


# -- the table ---------------------------------------------------------------------------

CLASSES = [
    ('stiff, n=4, norm(A) T=1e2..1e4', stiff_cases, 'engine'),
    ('stiff, strongly non-normal', non_normal_cases, 'engine'),
    ('(alt. method) Lyapunov route', lyapunov_route_cases, 'info'),
    ('stiff, n=30 (vs Lyapunov)', stiff_large_cases, 'engine'),
    ('unstable, eig <= +2, T <= 10', unstable_cases, 'engine'),
    ('unstable, V near 1e306', edge_of_range_cases, 'engine'),
    ('unstable, Gramians overflow', overflow_cases, 'engine'),
    ('M rank 1, 2 of m=3', rank_cases, 'engine'),
    ('M nearly singular', near_singular_weight_cases, 'engine'),
    ('cond(Sigma)=1e10..1e14', lambda q: conditioned_cases(q, (1e10, 1e12, 1e14)), 'engine'),
    ('cond(Sigma)=1e15..1e16', lambda q: conditioned_cases(q, (1e15, 1e16)), 'engine'),
    ('n=200 (and n=500)', large_cases, 'engine'),
    ('near REACH floor', reach_cases, 'engine'),
    ('scales: Sigma, A&T, w', scale_cases, 'engine'),
    ('probabilities: tails, gaps', lambda q: probability_cases(q, False), 'engine'),
    ('probability at huge energy', tail_cdf_cases, 'engine'),
    ('T/dt integer to 1e-9', step_cases, 'engine'),
    ('tiny dt, N up to 1e7', tiny_dt_cases, 'engine'),
    ('discrete vs O(N) recursion', recursion_cases, 'engine'),
    ('random hostile plants', random_cases, 'engine'),
    ('unstable, w scaled', unstable_direction_scale_cases, 'engine'),
    ('scales: huge w', huge_direction_cases, 'engine'),
    ('tiny gap, phi(z0) < 1e-290', lambda q: probability_cases(q, True), 'engine'),
    ('snr of unreachable w', negative_snr_cases, 'engine'),
    ('unstable, P0', unstable_initial_covariance_cases, 'engine'),
    ('scales: B', input_scale_cases, 'engine'),
    ('huge energy budget', huge_budget_cases, 'engine'),
    ('far baseline, tiny R', far_baseline_cases, 'engine'),
]


def run(quick, only=None):
    """Run the sweep; return (rows, reason codes)."""
    codes = {}
    rows = []
    for name, generate, kind in CLASSES:
        if only and not any(word in name for word in only):
            continue
        start = time.perf_counter()
        labels, cases = [], []
        for label, case in generate(quick):
            labels.append(label)
            cases.append(case)
        seconds = time.perf_counter() - start
        measured = [c for c in cases if c.error is not None]
        worst_case = max(measured, key=lambda c: c.error, default=None)
        ratio = max((c.error / c.tolerance for c in measured), default=None)
        refusals = Counter(c.refused for c in cases if c.refused)
        tags = []
        for reason, count in refusals.most_common():
            code = codes.setdefault(reason, f'R{len(codes) + 1}')
            tags.append(f'{count}x{code}')
        rows.append({'name': name, 'params': ', '.join(sorted(set(labels), key=labels.index)),
                     'cases': len(cases),
                     'error': worst_case.error if worst_case else None,
                     'tolerance': worst_case.tolerance if worst_case else None,
                     'ratio': ratio,
                     'refused': ' '.join(tags) or '0',
                     'nonfinite': sum(c.nonfinite for c in cases),
                     'wrong': sum(c.wrong for c in cases), 'seconds': seconds, 'kind': kind})
        print(f'  {name}: {len(cases)} cases, {seconds:.1f} s', file=sys.stderr, flush=True)
    return rows, codes


def format_table(rows, codes):
    """Return the table as Markdown-compatible text."""
    head = ('class', 'parameters', 'cases', 'worst rel. error', 'its tolerance',
            'worst error/tol', 'refused', 'NaN/inf', 'wrong', 'time [s]')
    lines = []
    body = []
    for row in rows:
        error = '-' if row['error'] is None else f"{row['error']:.1e}"
        tolerance = '-' if row['tolerance'] is None else f"{row['tolerance']:.0e}"
        ratio = '-' if row['ratio'] is None else f"{row['ratio']:.2g}"
        params = row['params'] if len(row['params']) <= 40 else row['params'][:37] + '...'
        body.append((row['name'], params, str(row['cases']), error, tolerance, ratio,
                     row['refused'], str(row['nonfinite']), str(row['wrong']),
                     f"{row['seconds']:.1f}"))
    widths = [max(len(head[i]), *(len(r[i]) for r in body)) for i in range(len(head))]
    lines.append('| ' + ' | '.join(h.ljust(w) for h, w in zip(head, widths)) + ' |')
    lines.append('|' + '|'.join('-' * (w + 2) for w in widths) + '|')
    for r in body:
        lines.append('| ' + ' | '.join(c.ljust(w) for c, w in zip(r, widths)) + ' |')
    lines.append('')
    lines.append('Refusal reasons (numbers shown as #):')
    for reason, code in codes.items():
        lines.append(f'  {code}: {reason}')
    return '\n'.join(lines)


def parser():
    """Return the parser of the sweep's options."""
    options = argparse.ArgumentParser(description=__doc__.strip().split('\n\n')[0])
    options.add_argument('--quick', action='store_true', help='fewer sizes and seeds')
    options.add_argument('--only', nargs='*', help='run only the classes whose name contains '
                         'one of these words')
    return options


def main(references, argv=()):
    """
    Run the sweep against ``references`` (the module of the references); return the exit status.

    ``argv`` holds the options of :func:`parser`.
    """
    global ref
    ref = references
    args = parser().parse_args(list(argv))
    start = time.perf_counter()
    rows, codes = run(args.quick, args.only)
    print(format_table(rows, codes))
    total = time.perf_counter() - start
    failing = [row for row in rows if (row['nonfinite'] or row['wrong']) and row['kind'] != 'info']
    print(f'\n{"quick" if args.quick else "full"} sweep: {sum(r["cases"] for r in rows)} cases '
          f'in {total:.0f} s; {len(failing)} row(s) with NaN/inf or wrong answers'
          + (f': {", ".join(r["name"] for r in failing)}' if failing else ''))
    return 1 if failing else 0
