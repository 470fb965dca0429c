"""
The engine against an independent 50-digit mpmath reference (``test/support/reference.py``).

Every expected value is computed by ``support.reference`` from the very floats the
engine was given (``mp.mpf`` of a double is exact), with other algorithms than
the engine's.  Errors are relative: ``||X - X_ref||_F / ||X_ref||_F`` for
matrices, together with the quadratic forms ``w^T G w`` of the tested
directions, and ``|x - x_ref| / |x_ref|`` for scalars.

Set ``QEELGS_ACCURACY_REPORT=/path/file.json`` to write the largest error seen
in each category when the module finishes.
"""

from dataclasses import dataclass
import functools
import json
import math
import os
from typing import Optional
import warnings

from mpmath import mp
import numpy as np
import pytest
from qeelgs_ros.engine import Model, ModelError, NumericalLimitError, Solver
from qeelgs_ros.engine.control import effort_factor
from qeelgs_ros.engine.discretize import discretize_zoh
from qeelgs_ros.engine.equality import Probability, quantile_gap
from qeelgs_ros.engine.gramians import discrete_gramian, gramian, gramians
from qeelgs_ros.engine.solver import ACCURACY_RTOL
import scipy.linalg
import support.reference as mpr

#: Gramians, energies and probabilities of ordinary systems.
TIGHT = 1e-10
#: Stiff and unstable Gramians.
HARD = 1e-8
#: Energies in the tails, matched filter and ZOH plans.
TAIL = 1e-9
#: Quantile gaps of 1e-9 in probability.
GAP = 1e-6

ACHIEVED = {}


def record(category, error):
    """Keep the largest relative error per category and return it as a float."""
    error = float(error)
    ACHIEVED[category] = max(ACHIEVED.get(category, 0.0), error)
    return error


@pytest.fixture(scope='module', autouse=True)
def accuracy_report():
    """Write :data:`ACHIEVED` to ``$QEELGS_ACCURACY_REPORT`` when the module ends."""
    yield
    path = os.environ.get('QEELGS_ACCURACY_REPORT')
    if path:
        with open(path, 'w') as stream:
            json.dump(dict(sorted(ACHIEVED.items())), stream, indent=1)


def rel(engine, reference):
    """Return the relative error of an engine value against an mp reference."""
    return float(mpr.relative_error(engine, reference))


def check(category, engine, reference, tolerance):
    """Assert ``rel(engine, reference) <= tolerance``, record the error and return it."""
    error = record(category, rel(engine, reference))
    assert error <= tolerance, f'{category}: relative error {error:.3g} > {tolerance:g}'
    return error


def check_gramian(category, engine, reference, w, tolerance):
    """Check a Gramian in Frobenius norm and in the quadratic form of ``w``."""
    engine = np.asarray(engine)
    assert np.isfinite(engine).all(), f'{category}: non-finite Gramian'
    check(category, engine, reference, tolerance)
    w = np.asarray(w, dtype=float)
    check(category + ' (w^T G w)', float(w @ engine @ w),
          mpr.quadratic(mpr.to_mp_vector(w), reference), tolerance)


def sym(matrix):
    """Return the exactly symmetric part of a float matrix."""
    return 0.5 * (matrix + matrix.T)


def spd(rng, n, floor=0.2):
    """Return a random symmetric positive definite matrix."""
    factor = rng.normal(size=(n, n))
    return sym(factor @ factor.T / n + floor * np.eye(n))


def reference_for(model):
    """Return the mp reference of a model's exact (validated, stored) fields."""
    return mpr.Reference(model.A, model.B, model.Sigma, model.horizon, model.w,
                         threshold=model.threshold, x0=model.x0, P0=model.P0, R=model.R)


def level_threshold(reference, level):
    """Return the float threshold that puts the model baseline at quantile ``-level``."""
    with mp.workdps(mpr.DPS):
        return float(reference.m0 - level * mp.sqrt(reference.v))


def check_energy(category, result, expected, tolerance):
    """Check an :class:`EnergyResult` against the reference ``min_energy`` dict."""
    for name in ('e_min', 'r2', 'z_gap', 'beta', 'shift', 'w_wc_w', 'w_v_w', 'p0', 'q0'):
        check(f'{category}: {name}', getattr(result, name), expected[name], tolerance)
    assert result.feasible


# -- the reference itself ------------------------------------------------------------------


def test_reference_lyapunov_matches_quadrature():
    """The two continuous-Gramian routes of the reference agree to ~45 digits."""
    rng = np.random.default_rng(3)
    for n, shift, horizon in ((2, -0.7, 2.0), (3, 0.4, 1.5)):
        A = mpr.to_mp_matrix(rng.normal(size=(n, n)) + shift * np.eye(n))
        Q = mpr.to_mp_matrix(spd(rng, n))
        lyapunov = mpr.gramian_lyapunov(A, Q, horizon)
        quadrature = mpr.gramian_quadrature(A, Q, horizon)
        assert rel(lyapunov, quadrature) < 1e-44


def test_reference_discrete_routes_and_series():
    """Plain sum = Stein equation; series and inverse routes of ``B_d`` agree."""
    rng = np.random.default_rng(4)
    A = mpr.to_mp_matrix(rng.normal(size=(3, 3)) - 0.5 * np.eye(3))
    B = mpr.to_mp_matrix(rng.normal(size=(3, 2)))
    Q = mpr.to_mp_matrix(spd(rng, 3))
    F = mpr.expm(A, 0.13)
    assert rel(mpr.discrete_gramian_sum(F, Q, 37), mpr.discrete_gramian_stein(F, Q, 37)) < 1e-44
    with mp.workdps(mpr.DPS):
        direct = mp.inverse(A) * (F - mp.eye(3)) * B
    assert rel(mpr.zoh_input(A, B, 0.13), direct) < 1e-44


def test_reference_quantiles():
    """``Phi(ppf(p)) = p`` to 45 digits from 1e-300 to 1 - 1e-16, and known values."""
    for p in (1e-300, 1e-30, 1e-12, 0.02, 0.3, 0.5, 0.7, 0.9, 1 - 2 ** -52):
        with mp.workdps(mpr.DPS):
            assert abs(mp.ncdf(mpr.ppf(p)) / mp.mpf(p) - 1) < 1e-45
    for q in (1e-300, 1e-12, 0.25):
        with mp.workdps(mpr.DPS):
            assert abs(mp.ncdf(-mpr.isf(q)) / mp.mpf(q) - 1) < 1e-45
    assert mp.almosteq(mpr.ppf(0.975), mp.mpf('1.959963984540054'), 1e-15)


def test_reference_is_stable_in_precision(monkeypatch):
    """The stiff reference at 50 digits agrees with the same at 80 digits."""
    A = [[-1e4, 3e3], [0.0, -1.0]]
    Q = [[1.0, 0.2], [0.2, 0.5]]
    low = mpr.gramian(mpr.to_mp_matrix(A), mpr.to_mp_matrix(Q), 1.0)
    monkeypatch.setattr(mpr, 'DPS', 80)
    high = mpr.gramian(mpr.to_mp_matrix(A), mpr.to_mp_matrix(Q), 1.0)
    assert rel(low, high) < 1e-40


# -- 1. seeded battery of random systems ---------------------------------------------------

SEEDS = tuple(range(20))
STEP_COUNTS = (1, 7, 50)


@dataclass(frozen=True)
class Case:
    """A random model, its reference and the probabilities of its queries."""

    model: Model
    reference: mpr.Reference
    p1: Optional[float]
    q1: Optional[float]
    p0: float


@functools.lru_cache(maxsize=None)
def battery(seed):
    """Return the :class:`Case` of a seed: n in 2..4, m in 1..3, stable or mildly unstable."""
    rng = np.random.default_rng(7919 * seed + 11)
    n = 2 + seed % 3
    m = 1 + (seed // 3) % 3
    A = rng.normal(size=(n, n)) * rng.uniform(0.4, 1.2)
    abscissa = float(np.linalg.eigvals(A).real.max())
    target = rng.uniform(0.05, 0.5) if seed % 4 == 3 else rng.uniform(-1.2, -0.1)
    A = A + (target - abscissa) * np.eye(n)
    B = rng.normal(size=(n, m))
    Sigma = spd(rng, n)
    horizon = float(rng.uniform(0.5, 3.0))
    w = rng.normal(size=n)
    x0 = rng.normal(size=n)
    P0 = None
    if seed % 3 == 1:
        factor = 0.6 * rng.normal(size=(n, n - 1))
        P0 = sym(factor @ factor.T)
    R = None
    if seed % 5 == 4:
        R = spd(rng, m, floor=0.5)
    level = rng.uniform(-1.5, 1.5)
    model = Model.create(A, B, Sigma, horizon, w, x0=x0, P0=P0, R=R)
    reference = reference_for(model)
    threshold = level_threshold(reference, level)
    model = model.replace(threshold=threshold)
    reference = reference.with_threshold(threshold)
    target = float(rng.uniform(0.02, 0.98))
    p0 = float(rng.uniform(0.05, 0.95))
    if seed % 2:
        return Case(model, reference, None, 1.0 - target, p0)
    return Case(model, reference, target, None, p0)


@functools.lru_cache(maxsize=None)
def sampled_reference(seed, steps):
    """Return (model with dt = T / N, its sampled reference)."""
    case = battery(seed)
    model = case.model.replace(sample_time=case.model.horizon / steps)
    return model, case.reference.with_sample_time(model.sample_time, steps)


@pytest.mark.parametrize('seed', SEEDS)
def test_battery_gramians(seed):
    """``e^{AT}``, ``V_T``, ``W_c`` and the effort factor of random systems to 1e-10."""
    case = battery(seed)
    model, ref = case.model, case.reference
    factor = effort_factor(model.B, model.Sigma, model.R)
    assert factor.rank == ref.rank
    check('battery: weight pinv', factor.pinv, ref.weight_pinv, TIGHT)
    check('battery: B W^+ B^T', factor.gram_weight, ref.Q, TIGHT)
    transition, (V, W) = gramians(model.A, [model.Sigma, factor.gram_weight], model.horizon)
    check('battery: e^{AT}', transition, ref.F, TIGHT)
    check_gramian('battery: V_T', V, ref.V, model.w, TIGHT)
    check_gramian('battery: W_c', W, ref.W, model.w, TIGHT)
    check_gramian('battery: gramian()', gramian(model.A, model.Sigma, model.horizon), ref.V,
                  model.w, TIGHT)
    cached = Solver(model).cache.horizon(model.horizon)
    check_gramian('battery: W_c', cached.W, ref.W, model.w, TIGHT)


@pytest.mark.parametrize('seed', SEEDS)
def test_battery_min_energy(seed):
    """R^2, baseline, E_min, beta and shift, baseline from the model or given."""
    case = battery(seed)
    solver = Solver(case.model)
    result = solver.min_energy(p1=case.p1, q1=case.q1)
    check_energy('battery', result, case.reference.min_energy(p1=case.p1, q1=case.q1), TIGHT)
    result = solver.min_energy(p1=case.p1, q1=case.q1, p0=case.p0)
    expected = case.reference.min_energy(p1=case.p1, q1=case.q1, p0=case.p0)
    check_energy('battery', result, expected, TIGHT)
    snr = solver.snr()
    check('battery: r2', snr.r2, case.reference.r2, TIGHT)
    check('battery: w_v_w', snr.w_v_w, case.reference.v, TIGHT)


@pytest.mark.parametrize('steps', STEP_COUNTS)
@pytest.mark.parametrize('seed', SEEDS)
def test_battery_sampled(seed, steps):
    """ZOH chain, V_N = V_T, W_zoh, W_d, E_zoh >= E_min and E_discrete, dt = T / N."""
    case = battery(seed)
    model, ref = sampled_reference(seed, steps)
    w = model.w
    chain = discretize_zoh(model.A, model.B, model.Sigma, model.sample_time)
    check('sampled: A_d', chain.A_d, ref.A_d, TIGHT)
    check('sampled: B_d', chain.B_d, ref.B_d, TIGHT)
    check_gramian('sampled: Sigma_d', chain.Sigma_d, ref.Sigma_d, w, TIGHT)
    solver = Solver(model)
    grams = solver.cache.sampled(model.horizon, model.sample_time)
    assert grams.steps == steps == ref.steps
    check_gramian('sampled: V_N', grams.V_N, ref.V_N, w, TIGHT)
    check_gramian('sampled: V_N vs V_T', grams.V_N, ref.V, w, TIGHT)
    check_gramian('sampled: W_zoh', grams.W_zoh, ref.W_zoh, w, TIGHT)
    check_gramian('sampled: W_discrete', grams.W_discrete, ref.W_discrete, w, TIGHT)
    assert rel(ref.V_N, ref.V) < 1e-14  # the exact identity, up to N dt != T in binary
    # The doubling sum alone, on the engine's own float F and Q.
    F, Q = chain.A_d, chain.Sigma_d
    check_gramian('sampled: discrete_gramian()', discrete_gramian(F, Q, steps),
                  mpr.discrete_gramian(mpr.to_mp_matrix(F), mpr.to_mp_matrix(Q), steps), w, TIGHT)
    result = solver.min_energy(p1=case.p1, q1=case.q1, p0=case.p0)
    expected = ref.min_energy(p1=case.p1, q1=case.q1, p0=case.p0)
    check('sampled: e_min_zoh', result.e_min_zoh, expected['e_min_zoh'], TIGHT)
    check('sampled: e_min_discrete', result.e_min_discrete, expected['e_min_discrete'], TIGHT)
    check('sampled: e_min', result.e_min, expected['e_min'], TIGHT)
    # A piecewise-constant input costs at least the continuous minimum (ERRATA 2).
    assert expected['e_min_zoh'] >= expected['e_min'] * (1 - mp.mpf(10) ** -40)
    assert result.e_min_zoh >= result.e_min * (1 - 1e-12)
    snr = solver.snr()
    with mp.workdps(mpr.DPS):
        check('sampled: r2_zoh', snr.r2_zoh, ref.w_wzoh_w / ref.v, TIGHT)
        check('sampled: r2_discrete', snr.r2_discrete, ref.w_wd_w / ref.v, TIGHT)


@pytest.mark.parametrize('seed', SEEDS)
def test_battery_probability_at_energy(seed):
    """``p1_max = Phi(z0 + sqrt(2 E R^2))`` and ``p1_min``, with complements, to 1e-10."""
    case = battery(seed)
    solver = Solver(case.model)
    for energy in (0.05, 0.8, 6.0):
        for p0 in (None, case.p0):
            result = solver.probability_at_energy(energy, p0=p0)
            expected = case.reference.probability_at_energy(energy, p0=p0)
            for name in ('p1_max', 'q1_max', 'p1_min', 'q1_min', 'z_shift', 'p0', 'q0'):
                check(f'probability_at_energy: {name}', getattr(result, name), expected[name],
                      TIGHT)


# -- 2. and 3. stiff and unstable Gramians -------------------------------------------------


def mixed(eigenvalues, seed):
    """Return ``S diag(eigenvalues) S^{-1}`` for a random well-conditioned S (cond < 10)."""
    rng = np.random.default_rng(seed)
    n = len(eigenvalues)
    while True:
        S = np.eye(n) + 0.5 * rng.normal(size=(n, n))
        if np.linalg.cond(S) < 10:
            return S @ np.diag(eigenvalues) @ np.linalg.inv(S)


HARD_CASES = {
    'stiff diag(-1e4, -1) mixed, T=1': (mixed([-1e4, -1.0], 1), 1.0),
    'stiff diag(-1e4, -1, -30) mixed, T=1': (mixed([-1e4, -1.0, -30.0], 2), 1.0),
    'stiff non-normal 2x2, T=1': (np.array([[-1e4, 3e3], [0.0, -1.0]]), 1.0),
    'stiff non-normal 3x3, T=2': (np.array([[-5e3, 2e3, 0.0], [0.0, -40.0, 30.0],
                                            [0.0, 0.0, -1.0]]), 2.0),
    'slow, long horizon ||A|| T = 1e4': (mixed([-0.5, -1.0], 3), 1e4),
    'unstable +2, -1, +0.5 mixed, T=10': (mixed([2.0, -1.0, 0.5], 4), 10.0),
    'unstable non-normal 2x2, T=10': (np.array([[2.0, 1.0], [0.0, -0.7]]), 10.0),
    'unstable rotation, T=10': (np.array([[0.3, 2.0], [-2.0, 0.3]]), 10.0),
    'unstable +2 4x4, T=5': (mixed([2.0, 1.0, -3.0, -0.2], 5), 5.0),
}


@functools.lru_cache(maxsize=None)
def hard_case(name):
    """Return (model, reference) of a stiff or unstable case."""
    A, horizon = HARD_CASES[name]
    n = A.shape[0]
    rng = np.random.default_rng(sorted(HARD_CASES).index(name))
    model = Model.create(A, rng.normal(size=(n, 1)), spd(rng, n), horizon, rng.normal(size=n),
                         x0=rng.normal(size=n))
    return model, reference_for(model)


@pytest.mark.parametrize('name', sorted(HARD_CASES))
def test_hard_gramians(name):
    """Stiff (||A|| T up to 1e4) and unstable (eigenvalue +2, T = 10) Gramians to 1e-8."""
    model, ref = hard_case(name)
    category = 'stiff' if 'unstable' not in name else 'unstable'
    check_gramian(f'{category}: V_T', gramian(model.A, model.Sigma, model.horizon), ref.V,
                  model.w, HARD)
    solver = Solver(model)
    cached = solver.cache.horizon(model.horizon)
    check_gramian(f'{category}: W_c', cached.W, ref.W, model.w, HARD)
    if mpr.frobenius(ref.F) > 1e-280:
        check(f'{category}: e^{{AT}}', cached.transition, ref.F, HARD)
    else:  # below the float range: zero is the correctly rounded answer
        assert np.abs(cached.transition).max() < 1e-280
    result = solver.min_energy(p1=0.8, p0=0.3)
    assert math.isfinite(result.e_min)
    check_energy(category, result, ref.min_energy(p1=0.8, p0=0.3), HARD)
    check(f'{category}: model p0', solver.min_energy(p1=0.8).p0, ref.baseline()[1], HARD)


def paper_route(A, Q, horizon):
    """
    Return the paper script's Gramian ``F12 (e^{-A^T T})^{-1}``.

    ``F12`` and ``e^{-A^T T}`` are blocks of ``expm([[A, Q], [0, -A^T]] T)``.
    """
    n = A.shape[0]
    block = np.zeros((2 * n, 2 * n))
    block[:n, :n] = A * horizon
    block[:n, n:] = Q * horizon
    block[n:, n:] = -A.T * horizon
    with np.errstate(all='ignore'), warnings.catch_warnings():
        warnings.simplefilter('ignore')
        exp_block = scipy.linalg.expm(block)
        try:
            return exp_block[:n, n:] @ np.linalg.inv(exp_block[n:, n:])
        except (np.linalg.LinAlgError, ValueError):
            return np.full((n, n), np.nan)


@pytest.mark.parametrize('name', ['stiff diag(-1e4, -1) mixed, T=1', 'stiff non-normal 2x2, T=1',
                                  'unstable non-normal 2x2, T=10'])
def test_paper_route_fails_where_engine_does_not(name):
    """
    ERRATA 7: the inverse-based route overflows or loses its digits; the engine does not.

    This shows the reference can tell a bad Gramian from a good one.
    """
    model, ref = hard_case(name)
    paper = paper_route(model.A, model.Sigma, model.horizon)
    paper_error = rel(paper, ref.V) if np.isfinite(paper).all() else math.inf
    assert paper_error > 1e-3
    assert rel(gramian(model.A, model.Sigma, model.horizon), ref.V) <= HARD


# Reproducer of an engine defect: w is the left eigenvector of the stable eigenvalue -0.7 of an
# unstable A (eigenvalues 2 and -0.7), so w^T V_T w ~ 1.43 and w^T W_c w ~ 0.714 (R^2 = 1/2,
# E_min = 1.6424 for 0.5 -> 0.9 at every T) while ||V_T||, ||W_c|| ~ e^{4T}.  The engine forms
# the full Gramians first and then the quadratic forms, so
# * T = 6, 8: w^T W_c w < 1e-10 lambda_max(W_c) |w|^2 (lambda_max = 1.3e10 at T = 6), so the
#   relative reachability test declares w unreachable: feasible False, e_min = inf;
# * T = 10: the cancellation leaves w^T V_T w = w^T W_c w = -8.0, and min_energy raises
#   ValueError('math domain error') from math.sqrt instead of answering.
# The exact answer is well conditioned: one-ulp changes of A and w move it by ~1e-12.
LEFT_EIGEN = {'A': [[2.0, 0.0], [2.7, -0.7]], 'B': [[1.0], [0.0]],
              'Sigma': [[1.0, 0.0], [0.0, 1.0]], 'w': [-1.0, 1.0]}


@pytest.mark.parametrize('horizon', [2.0, 4.0])
def test_left_eigen_direction_short_horizon(horizon):
    """The left-eigenvector direction is fine while ``e^{4T} eps`` stays small."""
    model = Model.create(horizon=horizon, **LEFT_EIGEN)
    result = Solver(model).min_energy(p1=0.9, p0=0.5)
    check_energy('unstable: left eigen w', result,
                 reference_for(model).min_energy(p1=0.9, p0=0.5), HARD)


@pytest.mark.parametrize('horizon', [6.0, 8.0, 10.0])
def test_left_eigen_direction_long_horizon_is_exact_or_refused(horizon):
    """
    Same direction on a longer horizon: the growing mode swamps w^T V_T w.

    The full Gramian's norm grows like e^{4T} while the quadratic form stays
    near 1.43, so rounding of the Gramian alone exceeds the form's accuracy
    budget.  The engine must then refuse, naming w and the reason; any number
    it does return must match mpmath to 1e-8.
    """
    model = Model.create(horizon=horizon, **LEFT_EIGEN)
    try:
        result = Solver(model).min_energy(p1=0.9, p0=0.5)
    except ModelError as error:
        assert error.field == 'w' and 'cannot be resolved' in error.reason
        assert 'growing modes' in error.reason
        return
    check_energy('left eigen w, long horizon', result,
                 reference_for(model).min_energy(p1=0.9, p0=0.5), HARD)


# -- 4. singular M and unreachable directions ----------------------------------------------

SINGULAR_B = {
    'rank 1 of 3': [[1.0, -2.0, 3.0], [2.0, -4.0, 6.0], [-1.0, 2.0, -3.0]],
    'rank 2 of 3': [[1.0, 0.0, 1.0], [2.0, -1.0, 1.0], [0.0, 1.0, 1.0]],
    'rank 1 of 2, zero column': [[0.5, 0.0], [-1.0, 0.0], [2.0, 0.0]],
}


@pytest.mark.parametrize('name', sorted(SINGULAR_B))
def test_singular_weight(name):
    """Rank-deficient B (exact in binary): E_min, E_zoh, E_discrete vs the mp pseudo-inverse."""
    rng = np.random.default_rng(len(name) + 100)
    B = np.array(SINGULAR_B[name])
    A = rng.normal(size=(3, 3)) - 1.5 * np.eye(3)
    model = Model.create(A, B, spd(rng, 3), 1.7, rng.normal(size=3), x0=rng.normal(size=3),
                         sample_time=1.7 / 7)
    ref = reference_for(model).with_sample_time(model.sample_time, 7)
    expected_rank = int(name.split()[1])
    assert ref.rank == expected_rank
    factor = effort_factor(model.B, model.Sigma)
    assert factor.rank == expected_rank
    check('singular M: M^+', factor.pinv, ref.weight_pinv, TIGHT)
    check_gramian('singular M: W_c', Solver(model).cache.horizon(model.horizon).W, ref.W,
                  model.w, TIGHT)
    result = Solver(model).min_energy(p1=0.93, p0=0.4)
    expected = ref.min_energy(p1=0.93, p0=0.4)
    check_energy('singular M', result, expected, TIGHT)
    check('singular M: e_min_zoh', result.e_min_zoh, expected['e_min_zoh'], TIGHT)
    check('singular M: e_min_discrete', result.e_min_discrete, expected['e_min_discrete'], TIGHT)


def unreachable_model(sample_time=None):
    """Return a plant whose third state is decoupled and not actuated (noise is coupled)."""
    rng = np.random.default_rng(8)
    A = [[-0.5, 1.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -0.3]]
    return Model.create(A, [[0.0], [1.0], [0.0]], spd(rng, 3), 2.0, [0.0, 0.0, 1.0],
                        x0=[0.3, -0.2, 0.5], sample_time=sample_time)


def test_unreachable_direction():
    """Direction e3 is not reachable: feasible False, e_min inf, a reason; p1 == p0 costs 0."""
    model = unreachable_model(sample_time=0.25)
    ref = reference_for(model)
    assert ref.w_wc_w == 0
    solver = Solver(model)
    result = solver.min_energy(p1=0.8, p0=0.4)
    assert not result.feasible
    assert result.e_min == math.inf
    assert 'not reachable' in result.reason
    assert result.r2 == 0.0
    assert result.e_min_zoh == math.inf and result.e_min_discrete == math.inf
    assert solver.min_energy(p1=0.8).e_min == math.inf
    same = solver.min_energy(p1=0.4, p0=0.4)
    assert same.feasible and same.e_min == 0.0 and same.z_gap == 0.0 and same.reason == ''
    assert same.e_min_zoh == 0.0 and same.e_min_discrete == 0.0
    snr = solver.snr()
    assert not snr.reachable and snr.r2 == 0.0 and snr.reason
    with pytest.raises(ModelError):
        solver.matched_filter(p1=0.8, p0=0.4)
    with pytest.raises(ModelError):
        solver.plan(p1=0.8, p0=0.4)
    plan = solver.plan(p1=0.4, p0=0.4)
    assert plan.energy == 0.0 and not plan.u.any()
    # The baseline is still the model's: variance of e3^T X_T includes the coupled noise.
    check('unreachable: model p0', solver.min_energy(p1=0.8).p0, ref.baseline()[1], TIGHT)
    check('unreachable: w_v_w', result.w_v_w, ref.v, TIGHT)


def test_partly_reachable_direction():
    """Direction e1 + e3 mixes the unreachable state in: E_min vs mpmath."""
    model = unreachable_model().replace(w=[1.0, 0.0, 1.0])
    ref = reference_for(model)
    result = Solver(model).min_energy(p1=0.8, p0=0.4)
    check_energy('singular M: partly reachable', result, ref.min_energy(p1=0.8, p0=0.4), TIGHT)


# -- 5. the R penalty ----------------------------------------------------------------------


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_r_penalty(seed):
    """With R given, W_c uses ``B R^-1 B^T`` (and E_zoh too); E_discrete keeps the chain's M_d."""
    rng = np.random.default_rng(500 + seed)
    n, m = 3, 2
    R = spd(rng, m, floor=0.3)
    model = Model.create(rng.normal(size=(n, n)) - np.eye(n), rng.normal(size=(n, m)),
                         spd(rng, n), 1.3, rng.normal(size=n), x0=rng.normal(size=n), R=R,
                         sample_time=1.3 / 7)
    ref = reference_for(model).with_sample_time(model.sample_time, 7)
    with mp.workdps(mpr.DPS):
        assert rel(ref.weight_pinv, mp.inverse(mpr.to_mp_matrix(R))) < 1e-45
    factor = effort_factor(model.B, model.Sigma, model.R)
    check('R: R^-1', factor.pinv, ref.weight_pinv, TIGHT)
    check('R: B R^-1 B^T', factor.gram_weight, ref.Q, TIGHT)
    solver = Solver(model)
    check_gramian('R: W_c', solver.cache.horizon(model.horizon).W, ref.W, model.w, TIGHT)
    result = solver.min_energy(p1=0.75, p0=0.2)
    expected = ref.min_energy(p1=0.75, p0=0.2)
    check_energy('R', result, expected, TIGHT)
    check('R: e_min_zoh', result.e_min_zoh, expected['e_min_zoh'], TIGHT)
    check('R: e_min_discrete', result.e_min_discrete, expected['e_min_discrete'], TIGHT)
    unweighted = reference_for(model.replace(R=None)).min_energy(p1=0.75, p0=0.2)
    assert rel(expected['e_min'], unweighted['e_min']) > 1e-3


# -- 6. random initial state ---------------------------------------------------------------


@pytest.mark.parametrize('rank', [1, 3])
def test_random_initial_state(rank):
    """ERRATA 4: the variance and p0 include ``e^{AT} P0 e^{A^T T}``."""
    rng = np.random.default_rng(60 + rank)
    n = 3
    factor = rng.normal(size=(n, rank))
    A = rng.normal(size=(n, n)) * 0.5 + 0.2 * np.eye(n)
    model = Model.create(A, rng.normal(size=(n, 2)), spd(rng, n), 2.0, rng.normal(size=n),
                         threshold=0.4, x0=rng.normal(size=n), P0=sym(factor @ factor.T))
    ref = reference_for(model)
    with mp.workdps(mpr.DPS):
        assert abs(ref.v / ref.w_v_w_noise - 1) > 0.01  # the P0 term matters here
    solver = Solver(model)
    result = solver.min_energy(p1=0.9)
    check_energy('P0', result, ref.min_energy(p1=0.9), TIGHT)
    check('P0: w_v_w', solver.snr().w_v_w, ref.v, TIGHT)
    at = solver.probability_at_energy(1.5)
    expected = ref.probability_at_energy(1.5)
    for name in ('p0', 'q0', 'p1_max', 'q1_max', 'p1_min', 'q1_min'):
        check(f'P0: {name}', getattr(at, name), expected[name], TIGHT)


# -- 7. tails ------------------------------------------------------------------------------


@functools.lru_cache(maxsize=None)
def plain_case():
    """Return a well-conditioned 3-state plant shared by the tail and gap tests."""
    rng = np.random.default_rng(77)
    model = Model.create(rng.normal(size=(3, 3)) - 1.2 * np.eye(3), rng.normal(size=(3, 2)),
                         spd(rng, 3), 1.5, rng.normal(size=3), x0=rng.normal(size=3))
    ref = reference_for(model)
    threshold = level_threshold(ref, 0.35)
    return model.replace(threshold=threshold), ref.with_threshold(threshold)


TAILS = [
    {'q1': 1e-12},
    {'q1': 1e-12, 'p0': 0.6},
    {'q1': 1e-300, 'p0': 0.6},
    {'q1': 1e-300},
    {'q1': 1e-15, 'q0': 1e-12},
    {'p1': 1e-13},
    {'p1': 1e-13, 'p0': 0.3},
    {'p1': 1e-300, 'p0': 0.3},
    {'p1': 1e-14, 'p0': 1e-10},
    {'p1': 0.5, 'q0': 1e-200},
]


def tail_id(query):
    """Return a readable test id of a tail query."""
    return ','.join(f'{key}={value:g}' for key, value in query.items())


@pytest.mark.parametrize('query', TAILS, ids=tail_id)
def test_tails(query):
    """Targets and baselines deep in either tail, given as p or complement, to 1e-9."""
    model, ref = plain_case()
    result = Solver(model).min_energy(**query)
    expected = ref.min_energy(**query)
    check('tails: e_min', result.e_min, expected['e_min'], TAIL)
    check('tails: z_gap', result.z_gap, expected['z_gap'], TAIL)
    with mp.workdps(mpr.DPS):
        z1 = expected['z0'] + expected['z_gap']
        check('tails: p1', result.p1, mpr.ncdf(z1), TAIL)
        check('tails: q1', result.q1, mpr.ncdf(-z1), TAIL)
    check('tails: p0', result.p0, expected['p0'], TAIL)
    check('tails: q0', result.q0, expected['q0'], TAIL)


@pytest.mark.parametrize('energy', [300.0, 1500.0])
def test_probability_at_energy_tails(energy):
    """Large budgets reach probabilities 1 - 1e-20 and beyond: complements to 1e-9."""
    model, ref = plain_case()
    result = Solver(model).probability_at_energy(energy)
    expected = ref.probability_at_energy(energy)
    for name in ('q1_max', 'p1_min', 'p1_max', 'q1_min'):
        check(f'tails: {name}', getattr(result, name), expected[name], TAIL)
    assert result.q1_max < 1e-20


def test_probability_representations():
    """``Probability.from_p / from_q / from_z`` against mpmath, tails included."""
    for p in (1e-300, 1e-13, 0.3, 0.7, 1 - 1e-9):
        prob = Probability.from_p(p)
        check('Probability: z', prob.z, mpr.ppf(p), 1e-13)
    for q in (1e-300, 1e-12, 0.3):
        prob = Probability.from_q(q)
        check('Probability: z', prob.z, mpr.isf(q), 1e-13)
    for z in (-37.5, -8.0, -0.3, 0.0, 2.0, 9.0):
        prob = Probability.from_z(z)
        check('Probability: p', prob.p, mpr.ncdf(z), 1e-13)
        with mp.workdps(mpr.DPS):
            check('Probability: q', prob.q, mpr.ncdf(-mp.mpf(z)), 1e-13)


# -- 8. tiny gaps --------------------------------------------------------------------------


def tiny_gaps():
    """Pairs (start, end) of keyword dicts whose probabilities differ by ~1e-9 or less."""
    p0 = 0.3
    return {
        'p0=0.3, p1=p0+1e-9': ({'p0': p0}, {'p1': p0 + 1e-9}),
        'p0=0.3, p1=p0-1e-9': ({'p0': p0}, {'p1': p0 - 1e-9}),
        'p0=0.3, p1=p0+1e-12': ({'p0': p0}, {'p1': p0 + 1e-12}),
        'q0=0.01, q1=q0-1e-9': ({'q0': 0.01}, {'q1': 0.01 - 1e-9}),
        'q0=1e-7, q1=q0-1e-16': ({'q0': 1e-7}, {'q1': 1e-7 - 1e-16}),
        'q0=0.3, q1=q0+1e-9': ({'q0': 0.3}, {'q1': 0.3 + 1e-9}),
        'p0=0.3, q1=0.7-1e-9 (mixed)': ({'p0': p0}, {'q1': 0.7 - 1e-9}),
        'p0=0.7, q1=0.3-1e-9 (mixed)': ({'p0': 0.7}, {'q1': 0.3 - 1e-9}),
        'q0=0.3, p1=0.7+1e-9 (mixed)': ({'q0': 0.3}, {'p1': 0.7 + 1e-9}),
        'q0=0.7, p1=0.3-1e-9 (mixed)': ({'q0': 0.7}, {'p1': 0.3 - 1e-9}),
    }


@pytest.mark.parametrize('name', sorted(tiny_gaps()))
def test_tiny_gaps(name):
    """Quantile gaps of probability differences ~1e-9 keep 1e-6 relative accuracy (or better)."""
    model, ref = plain_case()
    start, end = tiny_gaps()[name]
    result = Solver(model).min_energy(**start, **end)
    expected = ref.min_energy(**start, **end)
    mixed_kind = 'mixed' in name
    category = 'tiny gap (mixed p/q)' if mixed_kind else 'tiny gap'
    check(f'{category}: z_gap', result.z_gap, expected['z_gap'], GAP)
    check(f'{category}: e_min', result.e_min, expected['e_min'], GAP)
    # quantile_gap on its own, from the given representations.
    first = Probability.from_p(start['p0']) if 'p0' in start else Probability.from_q(start['q0'])
    second = Probability.from_p(end['p1']) if 'p1' in end else Probability.from_q(end['q1'])
    check(f'{category}: quantile_gap', quantile_gap(first, second), expected['z_gap'], GAP)


def test_tiny_gap_from_model_baseline():
    """
    p0 from the model, p1 = p0 +- 1e-9 and 1e-7: the gap is known to ~eps / delta at best.

    The answer is given to GAP with an estimate covering its error, or refused
    with an estimate above 1e-6 (the baseline's rounding, over a gap of 1e-9).
    """
    model, ref = plain_case()
    base = float(ref.baseline()[1])
    answered = 0
    for delta in (1e-9, -1e-9, 1e-7, -1e-7):
        p1 = base + delta
        try:
            result = Solver(model).min_energy(p1=p1)
        except NumericalLimitError as error:
            assert error.rel_error_estimate > ACCURACY_RTOL and 'refused' in error.reason
            assert abs(delta) < 1e-8
            continue
        answered += 1
        expected = ref.min_energy(p1=p1)
        check('tiny gap (model baseline): z_gap', result.z_gap, expected['z_gap'], GAP)
        check('tiny gap (model baseline): e_min', result.e_min, expected['e_min'], GAP)
        assert result.rel_error_estimate >= rel(result.e_min, expected['e_min'])
    assert answered >= 2


# -- 9. matched filter and ZOH plans -------------------------------------------------------


def drone(sample_time=None, sigma=0.5, horizon=1.0):
    """Return the paper's drone altitude gate (ERRATA 1)."""
    s2 = sigma * sigma
    return Model.create([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0]], [[s2, 0.0], [0.0, s2]],
                        horizon, [1.0, 0.0], sample_time=sample_time)


def control_cases():
    """(label, model, reference, query) for the matched-filter and plan tests."""
    cases = []
    for seed in (0, 4, 7, 9):
        case = battery(seed)
        cases.append((f'battery {seed}', case.model, case.reference,
                      {'p1': case.p1, 'q1': case.q1, 'p0': case.p0}))
    model = drone()
    cases.append(('drone', model, reference_for(model), {'p1': 0.9, 'p0': 0.7}))
    rng = np.random.default_rng(9)
    model = Model.create(rng.normal(size=(3, 3)) - np.eye(3), SINGULAR_B['rank 2 of 3'],
                         spd(rng, 3), 1.2, rng.normal(size=3), x0=rng.normal(size=3))
    cases.append(('singular M', model, reference_for(model), {'p1': 0.2, 'p0': 0.6}))
    return cases


CONTROL_CASES = {label: (model, ref, query) for label, model, ref, query in control_cases()}


@pytest.mark.parametrize('label', sorted(CONTROL_CASES))
def test_matched_filter(label):
    """Check ``u*(t)`` of ``.at``: energy and shift by 50-digit quadrature equal the theory."""
    model, ref, query = CONTROL_CASES[label]
    control = Solver(model).matched_filter(**query)
    expected = ref.min_energy(**query)
    horizon = model.horizon
    nodes = mpr.gauss_legendre(0, horizon, panels=mpr.panels_for(ref.A, horizon), count=16)
    times = np.array([float(s) for s, _ in nodes])
    u = control.at(times)
    energy, shift = ref.continuous_energy_and_shift(times, [c for _, c in nodes], u)
    check('matched filter: quadrature energy', energy, expected['e_min'], TAIL)
    check('matched filter: quadrature shift', shift, expected['shift'], TAIL)
    check('matched filter: energy', control.energy, expected['e_min'], TAIL)
    check('matched filter: shift', control.shift, expected['shift'], TAIL)
    check('matched filter: beta', control.beta, expected['beta'], TAIL)
    # Pointwise, on a uniform grid (the engine's adjoint recursion) and on the nodes.
    for grid in (np.linspace(0.0, horizon, 61), times[::11]):
        values = control.at(grid)
        with mp.workdps(mpr.DPS):
            rows = [ref.control(expected['beta'], t) for t in grid]
            error = max(mpr.frobenius(mpr.to_mp_vector(v) - r) for v, r in zip(values, rows))
            scale = max(mpr.frobenius(r) for r in rows)
        assert record('matched filter: u(t)', error / scale) <= TAIL


@pytest.mark.parametrize('mode', ['zoh', 'discrete'])
@pytest.mark.parametrize('steps', [7, 50])
@pytest.mark.parametrize('label', sorted(CONTROL_CASES))
def test_zoh_plan(label, steps, mode):
    """ZOH plans: shift and energy recomputed from ``u`` in 50 digits equal the theory."""
    model, ref, query = CONTROL_CASES[label]
    dt = model.horizon / steps
    plan = Solver(model).plan(mode=mode, sample_time=dt, **query)
    sampled = ref.with_sample_time(dt, steps)
    expected = sampled.min_energy(**query)
    target = expected['e_min_zoh' if mode == 'zoh' else 'e_min_discrete']
    energy, shift = sampled.zoh_energy_and_shift(plan.u, mode)
    check(f'plan {mode}: energy from u', energy, target, TAIL)
    check(f'plan {mode}: shift from u', shift, expected['shift'], TAIL)
    check(f'plan {mode}: e_min', plan.e_min, target, TAIL)
    check(f'plan {mode}: energy', plan.energy, target, TAIL)
    check(f'plan {mode}: shift', plan.shift, expected['shift'], TAIL)
    check(f'plan {mode}: target_shift', plan.target_shift, expected['shift'], TAIL)
    rows = sampled.zoh_sequence(expected['shift'], mode)
    with mp.workdps(mpr.DPS):
        reference_u = mp.matrix([list(row) for row in rows])
    check(f'plan {mode}: u', plan.u, reference_u, TAIL)


# -- 10. the drone example (ERRATA 1 and 2) ------------------------------------------------


def test_drone_errata_1():
    """R^2 = 0.25 exactly and E_min = 1.1465554336... for p0 = 0.7, p1 = 0.9."""
    model = drone()
    ref = reference_for(model)
    with mp.workdps(mpr.DPS):
        assert abs(ref.r2 - mp.mpf(1) / 4) < mp.mpf(10) ** -45
        exact = (mpr.ppf(0.9) - mpr.ppf(0.7)) ** 2 / (2 * (mp.mpf(1) / 4))
        assert mp.nstr(exact, 11) == '1.1465554336'
        assert abs(ref.min_energy(p1=0.9, p0=0.7)['e_min'] / exact - 1) < mp.mpf(10) ** -40
    result = Solver(model).min_energy(p1=0.9, p0=0.7)
    check('drone: r2', result.r2, mp.mpf(1) / 4, 1e-13)
    check('drone: e_min', result.e_min, exact, 1e-13)
    check('drone: w_wc_w', result.w_wc_w, mp.mpf(1) / 12, 1e-13)
    check('drone: w_v_w', result.w_v_w, mp.mpf(1) / 3, 1e-13)


@pytest.mark.parametrize('sigma', [0.1, 0.5, 3.0])
@pytest.mark.parametrize('horizon', [0.3, 1.0, 2.5, 7.0])
def test_drone_r2_closed_form(horizon, sigma):
    """``R_T^2 = T^2 / (3 + T^2)``, whatever sigma."""
    model = drone(sigma=sigma, horizon=horizon)
    with mp.workdps(mpr.DPS):
        T = mp.mpf(horizon)
        exact = T * T / (3 + T * T)
    assert rel(reference_for(model).r2, exact) < 1e-40
    check('drone: r2 closed form', Solver(model).snr().r2, exact, 1e-12)


@pytest.mark.parametrize('sample_time, percent', [(0.2, 1.0), (0.5, 6.7)])
def test_drone_errata_2(sample_time, percent):
    """The ZOH energy exceeds E_min by +1.0 % at dt = 0.2 and +6.7 % at dt = 0.5 (ERRATA 2)."""
    model = drone(sample_time=sample_time)
    steps = model.steps
    ref = reference_for(model).with_sample_time(sample_time, steps)
    expected = ref.min_energy(p1=0.9, p0=0.7)
    with mp.workdps(mpr.DPS):
        excess = expected['e_min_zoh'] / expected['e_min'] - 1
        # Closed form: w^T W_zoh w = dt^3 (N^3 / 3 - N / 12) / M against T^3 / (3 M).
        dt = mp.mpf(sample_time)
        closed = (mp.mpf(1) / 3) / (dt ** 3 * (mp.mpf(steps) ** 3 / 3 - mp.mpf(steps) / 12)) - 1
        assert abs(excess / closed - 1) < 1e-14
        # ERRATA 3: for this plant the chain's KL metric coincides with the ZOH one.
        assert abs(expected['e_min_discrete'] / expected['e_min_zoh'] - 1) < 1e-40
    result = Solver(model).min_energy(p1=0.9, p0=0.7)
    engine_excess = result.e_min_zoh / result.e_min - 1
    check('drone: ZOH excess', engine_excess, excess, TIGHT)
    check('drone: e_min_zoh', result.e_min_zoh, expected['e_min_zoh'], TIGHT)
    check('drone: e_min_discrete', result.e_min_discrete, expected['e_min_discrete'], TIGHT)
    assert round(100 * engine_excess, 1) == percent
    assert round(float(100 * excess), 1) == percent
