"""
Numerical edge cases of the engine, each checked against an independent computation.

Classes: stiff plants (||A||_1 T up to 1e4, normal and
non-normal), unstable plants (eigenvalues up to +2, T up to 10, and plants so
unstable that the Gramians or e^{AT} overflow), a singular effort weight
(M of rank 1 and 2 with m = 3), ill-conditioned Sigma (condition number 1e10,
1e12, 1e14), large state (n = 200, and n = 500 for one query), directions
just above and below the reachability tolerance, huge and tiny scales,
extreme probabilities, sample times that divide T only to 1e-9 relative, and
tiny sample times (N = 10^6).

No reference below uses the engine's route (Van Loan on a base interval,
then doubling; binary doubling of discrete sums; the whitened SVD of B):

* :func:`mp_gramian`, :func:`mp_gram_weight`, :func:`mp_chain`, :func:`mp_quantile`
  -- the 50-digit reference ``test/support/reference.py`` (mpmath's expm, the
  Kronecker-Lyapunov system or Gauss-Legendre quadrature, ``B M^+ B^T`` from
  mpmath's symmetric eigendecomposition, quantiles by Newton on ``log Phi``),
  rounded to floats;
* :func:`lyapunov_gramian` -- ``G = X - e^{AT} X e^{A^T T}`` with X from
  scipy.linalg.solve_continuous_lyapunov (stable A, moderate n);
* :func:`eigenbasis_gramian` -- the closed form for ``A = U diag(d) U^T``;
* :func:`quadrature_gramian` -- scipy.integrate.quad_vec of the integrand;
* :func:`recursion_gramian` -- the plain O(N) recursion ``S <- Q + F S F^T``
  over a chain built by :func:`reference_chain` (expm and quadrature);
* :func:`dense_gram_weight` -- ``B pinv(M) B^T`` with numpy.linalg.pinv.

Errors are relative: ``||X - X_ref||_F / ||X_ref||_F`` for matrices and
``|w^T X w - w^T X_ref w| / |w^T X_ref w|`` for the quadratic forms the answers
are made of.  The tolerances in :data:`TOLERANCE` are the ones stated in
docs/reliability.md.
"""

import math
import sys
import warnings

from hypothesis import given, HealthCheck, settings, strategies as st
from mpmath import mp
import numpy as np
import pytest
from qeelgs_ros.engine import Model, ModelError, NumericalLimitError, Solver
from qeelgs_ros.engine.gramians import doublings
from qeelgs_ros.engine.model import STEP_RTOL
from qeelgs_ros.engine.solver import ACCURACY_RTOL
import scipy.integrate
import scipy.linalg
import support.reference as mpr

#: Working precision of the mpmath references [decimal digits].
DPS = mpr.DPS
EPS = float(np.finfo(float).eps)

#: Stated tolerances (relative errors, see the module docstring).
TOLERANCE = {
    # Gramians V_T, W_c and the quadratic forms w^T G w of a generic w; e_min.
    # Stiff plants: this for normal A, see stiff_tolerance for non-normal A.
    'stiff': 1e-11,
    'unstable': 1e-11,
    'rank': 1e-12,
    'large': 1e-11,
    # V_T with ill-conditioned Sigma (any w, including Sigma's weakest direction).
    'sigma_V': 1e-12,
    # Scale invariance (Sigma, A and T rescaled): answers equal to this.
    'scale': 1e-12,
    # e_min from given probabilities in the tails; tiny quantile gaps.
    'probability': 1e-14,
    'tiny_gap': 1e-12,
    # probability_at_energy in the far tails (scipy's ndtr there).
    'tail_cdf': 1e-13,
    # Sampled Gramians against the O(N) recursion; closed forms at N = 10^6.
    'sampled': 1e-10,
    'tiny_dt': 1e-11,
    # Plans: energy and terminal shift summed from u against the closed forms.
    'plan': 1e-9,
}


def tail_cdf_tolerance(z):
    """
    Tolerance of ``Phi(z)`` deep in a tail: ``max(1e-13, 2 eps z^2)``.

    The argument z itself carries a rounding error of ``eps |z|``, and
    ``d log Phi / dz ~ |z|`` there, so ``Phi(z)`` is only determined to ``eps z^2``.
    """
    return max(TOLERANCE['tail_cdf'], 2 * EPS * z * z)


def transient_growth(A, horizon, points=40):
    """``max_t ||e^{At}||_2`` over a logarithmic grid of ``(0, T]`` (1 for normal stable A)."""
    times = horizon * np.logspace(-6, 0, points)
    return max(1.0, max(float(np.linalg.norm(scipy.linalg.expm(A * t), 2)) for t in times))


def stiff_tolerance(A, horizon):
    """
    Tolerance of the Gramians of a stable plant: ``max(1e-11, 1e3 eps growth^2)``.

    A perturbation dA of A moves ``e^{At}`` by up to ``t growth^2 ||dA||`` (growth
    = :func:`transient_growth`), so rounding is amplified by ``growth^2`` on
    non-normal plants.  The sweep measures at most ``150 eps growth^2`` (growth up
    to 7e3), and scipy's Bartels-Stewart route on the same data shows errors of
    the same size: the limit is the problem's conditioning, not the method.
    """
    return max(TOLERANCE['stiff'], 1e3 * EPS * transient_growth(A, horizon) ** 2)


def sigma_w_tolerance(condition):
    """
    Tolerance of ``W_c`` (and e_min) for a Sigma of condition number ``condition``.

    ``B M^+ B^T`` is formed from ``L^-1 B`` with the Cholesky factor L of Sigma,
    whose condition number is ``sqrt(condition)``; a backward-stable route loses
    up to ``eps * cond(L)`` relative accuracy.  The constant 1e4 covers the
    observed factor (below 600 in the sweep).
    """
    return max(TOLERANCE['rank'], 1e4 * EPS * math.sqrt(condition))


# -- references --------------------------------------------------------------------------

def to_float(matrix):
    """Round an mpmath matrix to a float ndarray."""
    return np.array(mpr.to_float_matrix(matrix))


def mp_gramian(A, Q, horizon):
    """
    ``int_0^T e^{As} Q e^{A^T s} ds`` at 50 digits, rounded (``support.reference.gramian``).

    ``Q`` may be a float array or an mpmath matrix (taken without rounding).

    Returns
    -------
    ndarray, shape (n, n)

    """
    return np.array(mpr.float_gramian(A, Q, horizon))


def mp_gram_weight(B, Sigma):
    """``B M^+ B^T`` with ``M = B^T Sigma^-1 B`` at 50 digits (mpmath matrix)."""
    return mpr.weight_gramian_input(B, Sigma)


def lyapunov_gramian(A, Q, horizon):
    """``X - e^{AT} X e^{A^T T}`` with ``A X + X A^T + Q = 0`` (stable A)."""
    X = scipy.linalg.solve_continuous_lyapunov(A, -Q)
    E = scipy.linalg.expm(A * horizon)
    gram = X - E @ X @ E.T
    return 0.5 * (gram + gram.T)


def eigenbasis_gramian(U, rates, Q, horizon):
    """Return the closed-form Gramian for ``A = U diag(rates) U^T`` (U orthogonal)."""
    sums = rates[:, None] + rates[None, :]
    safe = np.where(sums == 0.0, 1.0, sums)
    factor = np.where(sums == 0.0, horizon, np.expm1(sums * horizon) / safe)
    gram = U @ ((U.T @ Q @ U) * factor) @ U.T
    return 0.5 * (gram + gram.T)


def quadrature_gramian(A, Q, horizon):
    """``int_0^T e^{As} Q e^{A^T s} ds`` by adaptive Gauss-Kronrod (scipy quad_vec)."""
    def integrand(s):
        E = scipy.linalg.expm(A * s)
        return E @ Q @ E.T
    value, _ = scipy.integrate.quad_vec(integrand, 0.0, horizon, epsabs=0.0, epsrel=1e-13,
                                        norm='max', limit=2000)
    return 0.5 * (value + value.T)


def reference_chain(A, B, Sigma, dt):
    """ZOH chain ``(A_d, B_d, Sigma_d)``: expm of A, B_d and Sigma_d by quadrature."""
    A_d = scipy.linalg.expm(A * dt)
    B_d, _ = scipy.integrate.quad_vec(lambda s: scipy.linalg.expm(A * s) @ B, 0.0, dt,
                                      epsabs=0.0, epsrel=1e-13, norm='max')
    return A_d, B_d, quadrature_gramian(A, Sigma, dt)


def mp_chain(A, B, Sigma, dt):
    """ZOH chain ``(A_d, B_d, Sigma_d)`` at 50 digits, rounded to float arrays."""
    return tuple(np.array(part) for part in mpr.float_chain(A, B, Sigma, dt))


def recursion_gramian(F, Q, steps):
    """``sum_{j<N} F^j Q F^{jT}`` by the plain recursion ``S <- Q + F S F^T``."""
    S = np.zeros_like(Q)
    for _ in range(steps):
        S = Q + F @ S @ F.T
    return 0.5 * (S + S.T)


def dense_gram_weight(B, Sigma, rcond=1e-10):
    """``B pinv(B^T Sigma^-1 B) B^T`` with a dense pseudo-inverse."""
    M = B.T @ np.linalg.solve(Sigma, B)
    gram = B @ np.linalg.pinv(0.5 * (M + M.T), rcond=rcond, hermitian=True) @ B.T
    return 0.5 * (gram + gram.T)


def mp_quantile(p=None, q=None):
    """``Phi^-1(p)`` (or ``-Phi^-1(q)``) at 50 digits (an mpmath number)."""
    return mpr.quantile(p=p, q=q)


mp_energy = mpr.energy_of_gap


def rel_fro(value, reference):
    """Relative error in the Frobenius norm."""
    return float(np.linalg.norm(value - reference) / np.linalg.norm(reference))


def rel_form(w, value, reference):
    """Relative error of the quadratic form ``w^T X w``."""
    exact = float(w @ reference @ w)
    return abs(float(w @ value @ w) - exact) / abs(exact)


def rel(value, reference):
    """Relative error of a scalar."""
    return abs(value - reference) / abs(reference)


# -- random plants ---------------------------------------------------------------------

def orthogonal(rng, n):
    """Return a random orthogonal matrix."""
    q, r = np.linalg.qr(rng.standard_normal((n, n)))
    return q * np.sign(np.diag(r))


def spd(rng, n, condition=10.0, scale=1.0):
    """Return a random SPD matrix of the given condition number, largest eigenvalue ``scale``."""
    U = orthogonal(rng, n)
    S = U @ np.diag(scale * np.logspace(0, -math.log10(condition), n)) @ U.T
    return 0.5 * (S + S.T), U


def stiff_plant(norm_horizon, kind, n=4, seed=0):
    """
    Return a stable plant with rates spread over three decades and ``||A||_1 T = norm_horizon``.

    ``kind`` 'normal': ``U diag U^T``; 'non-normal': a rotated upper-triangular
    matrix whose off-diagonal part is 30 times the smallest rate.
    """
    rng = np.random.default_rng(seed)
    rates = -np.logspace(-1, 2, n)
    U = orthogonal(rng, n)
    core = np.diag(rates)
    if kind == 'non-normal':
        core = core + np.triu(rng.standard_normal((n, n)) * 30.0, 1)
    A = U @ core @ U.T
    horizon = norm_horizon / float(np.abs(A).sum(axis=0).max())
    return {'A': A, 'B': rng.standard_normal((n, 2)), 'Sigma': spd(rng, n)[0], 'horizon': horizon,
            'w': rng.standard_normal(n)}


def unstable_plant(rate, horizon, n=4, seed=0):
    """Return a non-normal plant with eigenvalues ``rate, rate/4, -1, -3`` (no pair sums to 0)."""
    rng = np.random.default_rng(seed)
    S = np.eye(n) + 0.4 * rng.standard_normal((n, n))
    A = S @ np.diag([rate, rate / 4, -1.0, -3.0][:n]) @ np.linalg.inv(S)
    L = rng.standard_normal((n, n))
    return {'A': A, 'B': rng.standard_normal((n, 2)), 'Sigma': spd(rng, n)[0], 'horizon': horizon,
            'w': rng.standard_normal(n), 'x0': rng.standard_normal(n), 'P0': 0.1 * L @ L.T,
            'threshold': 0.3}


def singular_weight_plant(rank, n=4, m=3, seed=0):
    """Return a stable plant whose B (integer entries: exact rank) has the given rank."""
    rng = np.random.default_rng(seed)
    while True:
        B = (rng.integers(-3, 4, (n, rank)) @ rng.integers(-2, 3, (rank, m))).astype(float)
        if np.linalg.matrix_rank(B) == rank:
            break
    A = rng.standard_normal((n, n)) - 2.0 * np.eye(n)
    return {'A': A, 'B': B, 'Sigma': spd(rng, n, condition=20.0)[0], 'horizon': 2.0,
            'w': rng.standard_normal(n)}


def conditioned_plant(condition, n=4, seed=0):
    """Return a stable plant whose Sigma has the given condition number, and its weakest w."""
    rng = np.random.default_rng(seed)
    Sigma, U = spd(rng, n, condition=condition)
    A = rng.standard_normal((n, n)) - 2.0 * np.eye(n)
    return {'A': A, 'B': rng.standard_normal((n, 2)), 'Sigma': Sigma, 'horizon': 1.5,
            'w': rng.standard_normal(n)}, U[:, -1]


def large_plant(n, seed=0, kind='non-normal'):
    """Return a random stable plant of dimension n (spectral abscissa about -0.5 or -0.1)."""
    rng = np.random.default_rng(seed)
    if kind == 'normal':
        U = orthogonal(rng, n)
        rates = -np.logspace(-1, 1, n)
        A = U @ np.diag(rates) @ U.T
        extra = {'U': U, 'rates': rates}
    else:
        A = rng.standard_normal((n, n)) / math.sqrt(n) - 1.5 * np.eye(n)
        extra = {}
    G = rng.standard_normal((n, n))
    Sigma = G @ G.T / n + 0.1 * np.eye(n)
    plant = {'A': A, 'B': rng.standard_normal((n, 3)), 'Sigma': 0.5 * (Sigma + Sigma.T),
             'horizon': 2.0, 'w': rng.standard_normal(n)}
    return plant, extra


# -- reference answers ------------------------------------------------------------------

def reference_answer(plant, V, W, p1=0.9, p0=None):
    """
    e_min and R^2 from reference Gramians (and a 50-digit e^{AT} for x0 and P0).

    The baseline is the model's (``p0 = None``) or the given one; the quantile
    gap is taken in 50 digits.
    """
    w = np.asarray(plant['w'], dtype=float)
    w_v_w = float(w @ V @ w)
    mean = 0.0
    if plant.get('P0') is not None or plant.get('x0') is not None:
        with mp.workdps(DPS):
            mean, spread = mpr.initial_state_terms(plant['A'], plant['horizon'], w,
                                                   plant.get('x0'), plant.get('P0'))
            w_v_w, mean = float(mp.mpf(w_v_w) + spread), float(mean)
    r2 = float(w @ W @ w) / w_v_w
    with mp.workdps(DPS):
        if p0 is None:
            z0 = (mp.mpf(mean) - mp.mpf(plant.get('threshold', 0.0))) / mp.sqrt(w_v_w)
        else:
            z0 = mp_quantile(p=p0)
        gap = mp_quantile(p=p1) - z0
    return {'r2': r2, 'e_min': mp_energy(gap, r2), 'w_v_w': w_v_w}


def solver_of(plant, **changes):
    """Return a solver for ``plant`` (a dict of Model.create keywords), with changes."""
    return Solver(Model.create(**{**plant, **changes}))


def finite_record(record, allow_infinite=()):
    """Assert every float field of a result record is finite (bar ``allow_infinite``)."""
    for key, value in record.__dict__.items():
        if isinstance(value, float) and key not in allow_infinite:
            assert math.isfinite(value), f'{key} = {value!r} in {record!r}'


def check_energy(result):
    """Assert the contract of an EnergyResult: finite where feasible, inf with a reason if not."""
    finite_record(result, allow_infinite=('e_min', 'beta', 'e_min_zoh', 'e_min_discrete'))
    if result.feasible:
        assert math.isfinite(result.e_min) and result.e_min >= 0.0
        assert math.isfinite(result.beta)
    else:
        assert result.e_min == math.inf and result.reason
    for value in (result.e_min_zoh, result.e_min_discrete):
        assert value is None or value == math.inf or (math.isfinite(value) and value >= 0.0)
    for p, q in ((result.p0, result.q0), (result.p1, result.q1)):
        assert 0.0 <= p <= 1.0 and 0.0 <= q <= 1.0 and abs(p + q - 1.0) <= 1e-15
    assert result.r2 >= 0.0 and result.w_v_w > 0.0


def expect_refusal(call, field, *words):
    """
    Call, expect a ModelError for ``field`` whose text contains every word; return it.

    A word given as a tuple is satisfied by any one of its members.
    """
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', RuntimeWarning)
        with pytest.raises(ModelError) as caught:
            call()
    text = str(caught.value)
    assert caught.value.field == field, text
    for word in words:
        alternatives = word if isinstance(word, tuple) else (word,)
        assert any(choice in text for choice in alternatives), text
    return caught.value


#: Words of a refusal for numbers beyond the floating-point range.
OUT_OF_RANGE = ('overflow', 'floating-point range')


# -- the references themselves -----------------------------------------------------------

def test_references_agree_with_each_other():
    plant = stiff_plant(10.0, 'non-normal', n=3, seed=4)
    A, Q, T = plant['A'], plant['Sigma'], plant['horizon']
    exact = mp_gramian(A, Q, T)
    assert rel_fro(lyapunov_gramian(A, Q, T), exact) < 1e-12
    assert rel_fro(quadrature_gramian(A, Q, T), exact) < 1e-12
    A_d, B_d, Sigma_d = mp_chain(A, plant['B'], Q, T / 7)
    for value, reference in zip((A_d, B_d, Sigma_d), reference_chain(A, plant['B'], Q, T / 7)):
        assert rel_fro(value, reference) < 1e-12
    dt = T / 50
    F = scipy.linalg.expm(A * dt)
    assert rel_fro(recursion_gramian(F, quadrature_gramian(A, Q, dt), 50),
                   mp_gramian(A, Q, 50 * dt)) < 1e-11
    B = plant['B']
    assert rel_fro(dense_gram_weight(B, Q), to_float(mp_gram_weight(B, Q))) < 1e-13
    assert float(mp_quantile(q=1e-300)) == pytest.approx(37.0471, abs=1e-4)
    assert float(mp_quantile(p=0.975)) == pytest.approx(1.959963984540054, rel=1e-15)


# -- stiff -------------------------------------------------------------------------------

@pytest.mark.parametrize('kind', ['normal', 'non-normal'])
@pytest.mark.parametrize('norm_horizon', [1e2, 1e3, 1e4])
def test_stiff_gramians_and_energy_match_50_digits(norm_horizon, kind):
    plant = stiff_plant(norm_horizon, kind)
    solver = solver_of(plant)
    grams = solver.cache.horizon(plant['horizon'])
    V = mp_gramian(plant['A'], plant['Sigma'], plant['horizon'])
    W = mp_gramian(plant['A'], mp_gram_weight(plant['B'], plant['Sigma']), plant['horizon'])
    w, tol = plant['w'], stiff_tolerance(plant['A'], plant['horizon'])
    assert rel_fro(grams.V, V) < tol and rel_fro(grams.W, W) < tol
    assert rel_form(w, grams.V, V) < tol and rel_form(w, grams.W, W) < tol
    result = solver.min_energy(p1=0.9, p0=0.2)
    check_energy(result)
    assert rel(result.e_min, reference_answer(plant, V, W, p0=0.2)['e_min']) < tol


def test_stiff_n30_matches_lyapunov():
    # Off-diagonal part 0.3 N(0, 1): transient growth about 10; scipy's Lyapunov solver
    # is itself accurate there (its residual grows with the growth too).
    rng = np.random.default_rng(30)
    n = 30
    U = orthogonal(rng, n)
    A = U @ (np.diag(-np.logspace(-1, 2, n))
             + 0.3 * np.triu(rng.standard_normal((n, n)), 1)) @ U.T
    horizon = 1e4 / float(np.abs(A).sum(axis=0).max())
    plant = {'A': A, 'B': rng.standard_normal((n, 4)), 'Sigma': spd(rng, n)[0], 'horizon': horizon,
             'w': rng.standard_normal(n)}
    solver = solver_of(plant)
    grams = solver.cache.horizon(horizon)
    V = lyapunov_gramian(A, plant['Sigma'], horizon)
    W = lyapunov_gramian(A, dense_gram_weight(plant['B'], plant['Sigma']), horizon)
    tol = stiff_tolerance(A, horizon)
    assert rel_fro(grams.V, V) < tol and rel_fro(grams.W, W) < tol
    assert rel_form(plant['w'], grams.W, W) < tol


def test_stiff_sampled_chain_matches_recursion():
    plant = stiff_plant(1e3, 'non-normal', n=3, seed=2)
    steps = 200
    dt = plant['horizon'] / steps
    solver = solver_of(plant, sample_time=dt)
    sampled = solver.cache.sampled(plant['horizon'], dt)
    A_d, B_d, Sigma_d = reference_chain(plant['A'], plant['B'], plant['Sigma'], dt)
    V_N = recursion_gramian(A_d, Sigma_d, steps)
    M = plant['B'].T @ np.linalg.solve(plant['Sigma'], plant['B'])
    q_zoh = B_d @ np.linalg.pinv(M) @ B_d.T / dt
    W_zoh = recursion_gramian(A_d, 0.5 * (q_zoh + q_zoh.T), steps)
    W_discrete = recursion_gramian(A_d, dense_gram_weight(B_d, Sigma_d), steps)
    for value, reference in ((sampled.V_N, V_N), (sampled.W_zoh, W_zoh),
                             (sampled.W_discrete, W_discrete)):
        assert rel_fro(value, reference) < max(TOLERANCE['sampled'],
                                               stiff_tolerance(plant['A'], plant['horizon']))
        assert rel_form(plant['w'], value, reference) < TOLERANCE['sampled']
    check_energy(solver.min_energy(p1=0.9))


# -- unstable ----------------------------------------------------------------------------

@pytest.mark.parametrize('horizon', [1.0, 5.0, 10.0])
@pytest.mark.parametrize('rate', [0.5, 2.0])
def test_unstable_gramians_and_energy_match_50_digits(rate, horizon):
    plant = unstable_plant(rate, horizon)
    solver = solver_of(plant)
    grams = solver.cache.horizon(horizon)
    V = mp_gramian(plant['A'], plant['Sigma'], horizon)
    W = mp_gramian(plant['A'], mp_gram_weight(plant['B'], plant['Sigma']), horizon)
    tol = TOLERANCE['unstable']
    assert rel_fro(grams.V, V) < tol and rel_fro(grams.W, W) < tol
    assert rel_form(plant['w'], grams.V, V) < tol and rel_form(plant['w'], grams.W, W) < tol
    assert rel_fro(grams.transition, np.array(mpr.float_transition(plant['A'], horizon))) < tol
    result = solver.min_energy(p1=0.97)
    check_energy(result)
    reference = reference_answer(plant, V, W, p1=0.97)
    assert rel(result.w_v_w, reference['w_v_w']) < tol
    assert rel(result.e_min, reference['e_min']) < tol


def test_unstable_at_the_edge_of_the_range_is_still_exact():
    # e^{2 lambda T} = e^{700}: V = expm1(700) / 70 = 1.4e302, still a double.  The
    # condition number of e^{lambda T} in lambda is lambda T = 350: expect ~1e-13.
    solver = solver_of({'A': [[35.0]], 'B': [[1.0]], 'Sigma': [[1.0]], 'horizon': 10.0,
                        'w': [1.0]})
    with mp.workdps(DPS):
        exact = float(mp.expm1(700) / 70)
    result = solver.min_energy(p1=0.9)
    check_energy(result)
    assert rel(result.w_v_w, exact) < TOLERANCE['unstable']
    assert result.r2 == pytest.approx(1.0, rel=1e-14)
    assert rel(result.e_min, mp_energy(mp_quantile(p=0.9), 1.0)) < 1e-14


OVERFLOWING = [
    # (A, T): the Gramians overflow while e^{AT} = e^{400} is finite ...
    ([[40.0]], 10.0),
    # ... e^{AT} itself overflows ...
    ([[100.0]], 10.0),
    # ... one unstable mode among stable ones, non-normal.
    ([[-1.0, 5.0, 0.0], [0.0, 80.0, 1.0], [0.0, 0.0, -3.0]], 10.0),
]


@pytest.mark.parametrize('A, horizon', OVERFLOWING)
def test_overflowing_plant_is_refused_naming_the_horizon(A, horizon):
    n = len(A)
    model = Model.create(A=A, B=np.ones((n, 1)), Sigma=np.eye(n), horizon=horizon,
                         w=np.ones(n), sample_time=horizon / 10)
    solver = Solver(model)
    calls = [solver.snr, lambda: solver.min_energy(p1=0.9),
             lambda: solver.probability_at_energy(1.0),
             lambda: solver.matched_filter(p1=0.9), lambda: solver.plan(p1=0.9),
             lambda: solver.plan(p1=0.9, mode='discrete'), solver.warm]
    for call in calls:
        expect_refusal(call, 'horizon', repr(horizon), OUT_OF_RANGE)


def test_overflowing_request_horizon_is_refused_and_the_model_still_answers():
    solver = solver_of({'A': [[2.0]], 'B': [[1.0]], 'Sigma': [[1.0]], 'horizon': 1.0, 'w': [1.0]})
    expect_refusal(lambda: solver.min_energy(p1=0.9, horizon=400.0), 'horizon', '400.0',
                   OUT_OF_RANGE)
    check_energy(solver.min_energy(p1=0.9))


@pytest.mark.parametrize('scale', [1.0, 10.0, 1e4, 1e-100])
def test_unstable_plant_with_a_scaled_direction_is_correct_or_refused(scale):
    # w^T V w = 1.4e302 |w|^2: beyond the range for |w| >= 15; R^2 = 1 whatever |w|.
    # (Until the engine normalized w, |w| = 1e4 gave R^2 = inf / inf = NaN, feasible.)
    solver = solver_of({'A': [[35.0]], 'B': [[1.0]], 'Sigma': [[1.0]], 'horizon': 10.0,
                        'w': [scale]})
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', RuntimeWarning)
        try:
            result = solver.min_energy(p1=0.9)
        except ModelError as error:
            assert error.field in ('horizon', 'w', 'event.w'), str(error)
            assert scale > 10.0, str(error)
            return
    check_energy(result)
    assert result.r2 == pytest.approx(1.0, rel=1e-12)
    assert rel(result.e_min, mp_energy(mp_quantile(p=0.9), 1.0)) < 1e-14


def test_unstable_plant_with_random_initial_state_is_correct_or_refused():
    plant = {'A': [[35.0]], 'B': [[1.0]], 'Sigma': [[1.0]], 'horizon': 10.0, 'w': [1.0],
             'P0': [[1e10]]}
    with mp.workdps(DPS):
        v = mp.expm1(700) / 70 + mp.e ** 700 * mp.mpf(1e10)
        r2 = float(mp.expm1(700) / 70 / v)
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', RuntimeWarning)
        try:
            result = solver_of(plant).min_energy(p1=0.9)
        except ModelError as error:
            assert error.field in ('horizon', 'initial_state.P0'), str(error)
            return
    assert rel(result.r2, r2) < 1e-12
    assert rel(result.e_min, mp_energy(mp_quantile(p=0.9), r2)) < 1e-12


# -- singular effort weight ---------------------------------------------------------------

@pytest.mark.parametrize('seed', [0, 1])
@pytest.mark.parametrize('rank', [1, 2])
def test_singular_weight_matches_pseudo_inverse(rank, seed):
    plant = singular_weight_plant(rank, seed=seed)
    solver = solver_of(plant, sample_time=0.05)
    effort = solver.cache.effort
    assert effort.rank == rank
    exact = mp_gram_weight(plant['B'], plant['Sigma'])
    tol = TOLERANCE['rank']
    assert rel_fro(effort.gram_weight, to_float(exact)) < tol
    assert rel_fro(dense_gram_weight(plant['B'], plant['Sigma']), to_float(exact)) < tol
    grams = solver.cache.horizon(plant['horizon'])
    V = mp_gramian(plant['A'], plant['Sigma'], plant['horizon'])
    W = mp_gramian(plant['A'], exact, plant['horizon'])
    assert rel_fro(grams.W, W) < tol and rel_form(plant['w'], grams.W, W) < tol
    result = solver.min_energy(p1=0.9, p0=0.3)
    check_energy(result)
    assert rel(result.e_min, reference_answer(plant, V, W, p0=0.3)['e_min']) < tol
    control = solver.matched_filter(p1=0.9, p0=0.3)
    assert np.isfinite(control.at(np.linspace(0.0, plant['horizon'], 7))).all()
    for mode in ('zoh', 'discrete'):
        plan = solver.plan(p1=0.9, p0=0.3, mode=mode)
        assert np.isfinite(plan.u).all()
        assert rel(plan.energy, plan.e_min) < TOLERANCE['plan']
        assert rel(plan.shift, plan.target_shift) < TOLERANCE['plan']


# -- ill-conditioned Sigma ---------------------------------------------------------------

@pytest.mark.parametrize('condition', [1e10, 1e12, 1e14])
def test_ill_conditioned_sigma_is_accurate_to_the_stated_bound(condition):
    plant, weakest = conditioned_plant(condition)
    solver = solver_of(plant)
    grams = solver.cache.horizon(plant['horizon'])
    V = mp_gramian(plant['A'], plant['Sigma'], plant['horizon'])
    W = mp_gramian(plant['A'], mp_gram_weight(plant['B'], plant['Sigma']), plant['horizon'])
    tol_v, tol_w = TOLERANCE['sigma_V'], sigma_w_tolerance(condition)
    assert rel_fro(grams.V, V) < tol_v
    for w in (plant['w'], weakest):
        assert rel_form(w, grams.V, V) < tol_v
        assert rel_form(w, grams.W, W) < tol_w
    assert rel_fro(grams.W, W) < tol_w
    for w in (plant['w'], weakest):
        # The error of the engine's R_T^2 (and so of e_min), from its own factors.
        error = rel(grams.W_factor.form(w)[0] / grams.V_factor.form(w)[0],
                    float(w @ W @ w) / float(w @ V @ w))
        try:
            result = solver.min_energy(p1=0.9, p0=0.4, w=w)
        except NumericalLimitError as refusal:
            # Refused only where the estimate is honest: above the limit, and covering the
            # error that the answer would have had (within 100x of it).
            assert error <= ACCURACY_RTOL < refusal.rel_error_estimate <= 100.0 * error
            continue
        check_energy(result)
        exact = reference_answer({**plant, 'w': w}, V, W, p0=0.4)['e_min']
        assert rel(result.e_min, exact) < tol_w
        assert rel(result.e_min, exact) <= result.rel_error_estimate <= ACCURACY_RTOL


@pytest.mark.parametrize('condition', [1e12, 1e14])
def test_ill_conditioned_sigma_sampled_answers_are_finite_and_consistent(condition):
    plant, _ = conditioned_plant(condition, seed=1)
    solver = solver_of(plant, sample_time=plant['horizon'] / 30)
    result = solver.min_energy(p1=0.9, p0=0.4)
    check_energy(result)
    sampled = solver.cache.sampled(plant['horizon'], solver.model.sample_time)
    grams = solver.cache.horizon(plant['horizon'])
    assert rel_fro(sampled.V_N, grams.V) < TOLERANCE['sigma_V']
    # The ZOH energy of a piecewise-constant input is never below the continuous minimum.
    assert result.e_min_zoh >= result.e_min * (1 - sigma_w_tolerance(condition))


# -- large state -------------------------------------------------------------------------

def test_n200_matches_lyapunov_and_the_sampled_path():
    plant, _ = large_plant(200)
    solver = solver_of(plant, sample_time=plant['horizon'] / 100)
    grams = solver.cache.horizon(plant['horizon'])
    V = lyapunov_gramian(plant['A'], plant['Sigma'], plant['horizon'])
    W = lyapunov_gramian(plant['A'], dense_gram_weight(plant['B'], plant['Sigma']),
                         plant['horizon'])
    tol = TOLERANCE['large']
    assert rel_fro(grams.V, V) < tol and rel_fro(grams.W, W) < tol
    assert rel_form(plant['w'], grams.V, V) < tol and rel_form(plant['w'], grams.W, W) < tol
    sampled = solver.cache.sampled(plant['horizon'], solver.model.sample_time)
    assert rel_fro(sampled.V_N, grams.V) < tol
    result = solver.min_energy(p1=0.9, p0=0.1)
    check_energy(result)
    assert rel(result.e_min, reference_answer(plant, V, W, p0=0.1)['e_min']) < tol
    assert result.e_min_zoh >= result.e_min
    plan = solver.plan(p1=0.9, p0=0.1)
    assert np.isfinite(plan.u).all() and rel(plan.energy, plan.e_min) < TOLERANCE['plan']


def test_n500_one_query_matches_the_eigenbasis_closed_form():
    plant, basis = large_plant(500, kind='normal')
    result = solver_of(plant).min_energy(p1=0.9, p0=0.1)
    check_energy(result)
    U, rates, T = basis['U'], basis['rates'], plant['horizon']
    V = eigenbasis_gramian(U, rates, plant['Sigma'], T)
    W = eigenbasis_gramian(U, rates, dense_gram_weight(plant['B'], plant['Sigma']), T)
    w, tol = plant['w'], TOLERANCE['large']
    assert rel(result.w_v_w, float(w @ V @ w)) < tol
    assert rel(result.w_wc_w, float(w @ W @ w)) < tol
    assert rel(result.e_min, reference_answer(plant, V, W, p0=0.1)['e_min']) < tol


# -- reachability tolerance -------------------------------------------------------------

def reach_floor(A, horizon):
    """
    Smallest ``w^T W_c w / (lambda_max(W_c) |w|^2)`` the solver resolves (solver.resolution).

    A direction is reachable when the estimated relative error
    ``(k + 1) eps lambda_max |w|^2 / w^T W_c w`` (k doublings) is at most ACCURACY_RTOL.
    """
    return (doublings(np.asarray(A, dtype=float), horizon) + 1) * EPS / ACCURACY_RTOL


def nearly_unreachable(factor, rotate=True):
    """
    Return a plant and a direction with ``w^T W_c w = factor * floor * lambda_max(W_c) |w|^2``.

    Decoupled modes with rates (-1, -2, -0.5) and the input on the first one only:
    ``W_c = diag(W11, 0, 0)`` with ``W11 = 1 - e^{-2T}`` in the plant's basis, so
    with ``w = (c, s, 0)`` the ratio is exactly ``c^2``.  ``rotate`` applies an
    orthogonal change of basis so that the zeros are not exact in floating point.
    """
    A = np.diag([-1.0, -2.0, -0.5])
    B = np.array([[1.0], [0.0], [0.0]])
    Sigma = np.diag([2.0, 1.0, 3.0])
    horizon = 1.5
    if rotate:
        Q = orthogonal(np.random.default_rng(2), 3)
    else:
        Q = np.eye(3)
    A_rot = Q @ A @ Q.T
    c2 = factor * reach_floor(A_rot, horizon)
    w = np.array([math.sqrt(c2), math.sqrt(1.0 - c2), 0.0])
    # M = 1/2, B M^+ B^T = diag(2, 0, 0); V = diag(1 - e^{-2T}, (1 - e^{-4T}) / 4, ...).
    W11 = -math.expm1(-2.0 * horizon)
    exact = {'w_wc_w': c2 * W11, 'w_v_w': c2 * W11 + (1.0 - c2) * -math.expm1(-4.0 * horizon) / 4}
    plant = {'A': A_rot, 'B': Q @ B, 'Sigma': Q @ Sigma @ Q.T, 'horizon': horizon, 'w': Q @ w}
    plant['Sigma'] = 0.5 * (plant['Sigma'] + plant['Sigma'].T)
    return plant, exact


@pytest.mark.parametrize('rotate', [False, True])
@pytest.mark.parametrize('factor', [1.001, 1.01, 10.0])
def test_direction_just_above_the_reach_floor_is_answered_to_the_claimed_accuracy(factor,
                                                                                  rotate):
    plant, exact = nearly_unreachable(factor, rotate)
    solver = solver_of(plant, sample_time=0.05)
    result = solver.min_energy(p1=0.9, p0=0.5)
    check_energy(result)
    assert result.feasible
    # The solver's own claim for a resolved form: relative error <= ACCURACY_RTOL.
    tol = ACCURACY_RTOL
    assert rel(result.w_wc_w, exact['w_wc_w']) < tol
    assert rel(result.w_v_w, exact['w_v_w']) < 1e-14
    r2 = exact['w_wc_w'] / exact['w_v_w']
    assert rel(result.e_min, mp_energy(mp_quantile(p=0.9), r2)) < tol
    assert rel(solver.matched_filter(p1=0.9, p0=0.5).energy, result.e_min) < tol
    # The sampled Gramians take more doublings, so their floor is higher: near the
    # continuous floor a plan is either answered or refused, consistently with e_min_zoh.
    if result.e_min_zoh == math.inf:
        expect_refusal(lambda: solver.plan(p1=0.9, p0=0.5), 'w', 'not reachable')
    else:
        plan = solver.plan(p1=0.9, p0=0.5)
        assert np.isfinite(plan.u).all() and rel(plan.shift, plan.target_shift) < tol
        assert rel(plan.e_min, result.e_min_zoh) < 1e-12


@pytest.mark.parametrize('rotate', [False, True])
@pytest.mark.parametrize('factor', [0.999, 0.99, 0.0])
def test_direction_below_the_old_reach_floor_is_answered_or_unreachable(factor, rotate):
    # The factored Gramians resolve u^T W_c u far below lambda_max(W_c) eps: such a
    # direction is answered to its estimate; only a zero form (factor 0) is unreachable.
    plant, exact = nearly_unreachable(factor, rotate)
    solver = solver_of(plant, sample_time=0.05)
    result = solver.min_energy(p1=0.9, p0=0.5)
    check_energy(result)
    if factor > 0.0 or result.feasible:
        assert result.feasible and result.rel_error_estimate <= ACCURACY_RTOL
        error = rel(result.w_wc_w, exact['w_wc_w']) if exact['w_wc_w'] else 0.0
        assert error <= result.rel_error_estimate + 1e-15
        r2 = exact['w_wc_w'] / exact['w_v_w']
        assert rel(result.e_min, mp_energy(mp_quantile(p=0.9), r2)) <= (
            result.rel_error_estimate + 1e-14)
        return
    assert not result.feasible and result.r2 == 0.0 and result.e_min == math.inf
    assert 'not reachable' in result.reason and 'not resolved from zero' in result.reason
    assert result.e_min_zoh == math.inf and result.e_min_discrete == math.inf
    assert solver.snr().r2 == 0.0 and not solver.snr().reachable
    assert solver.probability_at_energy(10.0, p0=0.5).p1_max == 0.5
    assert solver.min_energy(p1=0.5, p0=0.5).e_min == 0.0
    expect_refusal(lambda: solver.matched_filter(p1=0.9, p0=0.5), 'w', 'not reachable')
    expect_refusal(lambda: solver.plan(p1=0.9, p0=0.5), 'w', 'not reachable')


def test_unreachable_direction_never_has_a_negative_snr():
    # Regression: r2_zoh / r2_discrete were once returned without the reachability cut
    # (about -3e-17 here).
    plant, _ = nearly_unreachable(0.0, rotate=True)
    solver = solver_of(plant, sample_time=0.05)
    snr = solver.snr()
    plan = solver.plan(p1=0.5, p0=0.5)
    assert min(snr.r2, snr.r2_zoh, snr.r2_discrete, plan.r2) >= 0.0


# -- scales ------------------------------------------------------------------------------

def scale_plant():
    """Return the damped oscillator used for the scaling laws."""
    return {'A': np.array([[0.0, 1.0], [-2.0, -0.5]]), 'B': np.array([[0.0], [1.0]]),
            'Sigma': np.diag([1.0, 3.0]), 'horizon': 2.0, 'w': np.array([1.0, 0.3]),
            'sample_time': 0.01}


@pytest.mark.parametrize('scale', [1e-8, 1e8, 1e-150, 1e150])
def test_sigma_scale_leaves_every_answer_unchanged(scale):
    plant = scale_plant()
    base = solver_of(plant).min_energy(p1=0.9, p0=0.2)
    scaled = solver_of(plant, Sigma=plant['Sigma'] * scale).min_energy(p1=0.9, p0=0.2)
    check_energy(scaled)
    for key in ('e_min', 'r2', 'e_min_zoh', 'e_min_discrete'):
        assert rel(getattr(scaled, key), getattr(base, key)) < TOLERANCE['scale'], key
    assert rel(scaled.w_v_w, base.w_v_w * scale) < TOLERANCE['scale']
    V = mp_gramian(plant['A'], plant['Sigma'], plant['horizon'])
    W = mp_gramian(plant['A'], mp_gram_weight(plant['B'], plant['Sigma']), plant['horizon'])
    assert rel(scaled.e_min, reference_answer(plant, V, W, p0=0.2)['e_min']) < 1e-12


@pytest.mark.parametrize('c', [1e-3, 1e3, 1e6])
def test_time_scaling_a_t_and_sigma_leaves_the_gramians_unchanged(c):
    # int_0^{T/c} e^{cAs} (c Sigma) e^{cA^T s} ds = int_0^T e^{Au} Sigma e^{A^T u} du.
    plant = scale_plant()
    base = solver_of(plant).cache.horizon(plant['horizon'])
    solver = solver_of(plant, A=plant['A'] * c, Sigma=plant['Sigma'] * c,
                       horizon=plant['horizon'] / c, sample_time=plant['sample_time'] / c)
    grams = solver.cache.horizon(plant['horizon'] / c)
    assert rel_fro(grams.V, base.V) < TOLERANCE['scale']
    assert rel_fro(grams.W, base.W) < TOLERANCE['scale']
    result = solver.min_energy(p1=0.9, p0=0.2)
    check_energy(result)
    reference = solver_of(plant).min_energy(p1=0.9, p0=0.2)
    for key in ('e_min', 'e_min_zoh', 'e_min_discrete'):
        assert rel(getattr(result, key), getattr(reference, key)) < TOLERANCE['scale'], key


@pytest.mark.parametrize('scale', [1e-100, 1e-8, 1e8, 1e16])
def test_moderate_input_scale_leaves_every_answer_unchanged(scale):
    # R^2 does not depend on the scale of B (M^+ scales as 1/c^2, B M^+ B^T not at all).
    plant = scale_plant()
    base = solver_of(plant).min_energy(p1=0.9, p0=0.2)
    scaled = solver_of(plant, B=plant['B'] * scale).min_energy(p1=0.9, p0=0.2)
    check_energy(scaled)
    for key in ('e_min', 'e_min_zoh', 'e_min_discrete'):
        assert rel(getattr(scaled, key), getattr(base, key)) < 1e-12, key


@pytest.mark.parametrize('scale', [1e40, 1e100, 1e200, 1e150, 1e300])
def test_huge_input_scale_leaves_the_sampled_energies_unchanged_or_is_refused(scale):
    # Beyond about 1e150, B^T Sigma^-1 B leaves the floating-point range: refused, naming why.
    plant = scale_plant()
    base = solver_of(plant).min_energy(p1=0.9, p0=0.2)
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', RuntimeWarning)
        try:
            scaled = solver_of(plant, B=plant['B'] * scale).min_energy(p1=0.9, p0=0.2)
        except ModelError as error:
            assert error.field in ('system.B', 'horizon', 'sample_time'), str(error)
            return
    for key in ('e_min', 'e_min_zoh', 'e_min_discrete'):
        assert rel(getattr(scaled, key), getattr(base, key)) < 1e-10, key


@pytest.mark.parametrize('scale', [1e-100, 1e-150, 1e-300, 1e100, 1e150])
def test_direction_scale_is_answered_unchanged_or_refused(scale):
    # R^2 and e_min do not depend on |w|; w^T V w under- or overflows for extreme scales.
    plant = scale_plant()
    base = solver_of(plant).min_energy(p1=0.9, p0=0.2)
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', RuntimeWarning)
        try:
            result = solver_of(plant, w=plant['w'] * scale).min_energy(p1=0.9, p0=0.2)
        except ModelError as error:
            assert error.field in ('w', 'event.w'), str(error)
            return
    check_energy(result)
    for key in ('e_min', 'r2', 'e_min_zoh', 'e_min_discrete'):
        assert rel(getattr(result, key), getattr(base, key)) < TOLERANCE['scale'], key


# -- extreme probabilities ---------------------------------------------------------------

def drone():
    """Return the drone example: R^2 = T^2 / (3 + T^2) = 1/4 exactly at T = 1 (ERRATA 1)."""
    return {'A': [[0.0, 1.0], [0.0, 0.0]], 'B': [[0.0], [1.0]],
            'Sigma': [[0.25, 0.0], [0.0, 0.25]], 'horizon': 1.0, 'w': [1.0, 0.0]}


def reference_gap(query):
    """Return the 50-digit gap ``Phi^-1(p1) - Phi^-1(p0)`` of a query (p0 = 1/2 if absent)."""
    with mp.workdps(DPS):
        z1 = mp_quantile(q=query['q1']) if 'q1' in query else mp_quantile(p=query['p1'])
        if 'q0' in query:
            z0 = mp_quantile(q=query['q0'])
        elif 'p0' in query:
            z0 = mp_quantile(p=query['p0'])
        else:
            z0 = mp.mpf(0)
        return z1 - z0


TAIL_QUERIES = [
    {'q1': 1e-300}, {'p1': 1e-300}, {'q1': 5e-324}, {'p1': 5e-324},
    {'p1': 0.9, 'p0': 1 - 1e-16}, {'p1': 0.9, 'q0': 1e-16}, {'q1': 1e-300, 'p0': 1e-300},
]
TINY_GAP_QUERIES = [
    {'p1': 0.5 + 2 ** -53, 'p0': 0.5},
    {'q1': 1e-300, 'q0': 2e-300}, {'q1': 1e-16, 'p0': 1 - 1.2e-16},
    {'q1': 1e-200, 'q0': 1e-200 * (1 + 1e-12)}, {'p1': 1e-250, 'p0': 1e-250 * (1 + 1e-9)},
]


@pytest.mark.parametrize('query', TAIL_QUERIES + TINY_GAP_QUERIES, ids=str)
def test_extreme_probabilities_match_50_digits(query):
    result = Solver(Model.create(**drone())).min_energy(**query)
    check_energy(result)
    gap = reference_gap(query)
    tol = TOLERANCE['probability'] if query in TAIL_QUERIES else TOLERANCE['tiny_gap']
    assert rel(result.z_gap, float(gap)) < tol
    assert rel(result.e_min, mp_energy(gap, 0.25)) < 2 * tol
    for name in ('p1', 'q1', 'p0', 'q0'):
        if name in query:
            assert getattr(result, name) == float(query[name])


@pytest.mark.parametrize('p', [1e-295, 1e-300, 1e-305])
@pytest.mark.parametrize('gap', [1e-9, 1e-7, 1e-5])
def test_tiny_gap_deep_in_the_tail_keeps_its_digits(p, gap):
    # Regression: below phi(z0) = 1e-290 the compensated step was once skipped
    # (4e-7 error at p = 1e-300, gap 1e-7; 8e-5 at p = 1e-305).
    query = {'p1': p, 'p0': p * (1 + gap)}
    result = Solver(Model.create(**drone())).min_energy(**query)
    check_energy(result)
    assert rel(result.z_gap, float(reference_gap(query))) < TOLERANCE['tiny_gap']


@pytest.mark.parametrize('energy, R', [(1e308, None), (1e10, [[1e-300]])])
def test_probability_at_a_huge_budget_has_a_finite_quantile_shift(energy, R):
    solver = Solver(Model.create(**drone(), R=R))
    result = solver.probability_at_energy(energy)
    r2 = 0.25 if R is None else 1e300
    with mp.workdps(DPS):
        exact = float(mp.sqrt(2 * mp.mpf(energy) * mp.mpf(r2)))
    assert rel(result.r2, r2) < 1e-14
    finite_record(result)
    assert rel(result.z_shift, exact) < 1e-14
    assert result.p1_max == 1.0 and result.q1_max == 0.0


def test_far_baseline_with_a_cheap_input_has_a_finite_energy():
    plant = {**drone(), 'R': [[1e-300]], 'x0': [-1e160, 0.0]}
    result = Solver(Model.create(**plant)).min_energy(p1=0.9)
    with mp.workdps(DPS):
        # R^2 = (T^3 / 3R) / (sigma^2 (T + T^3 / 3)) = 1e300 exactly; z0 = -1e160 sqrt(3).
        r2 = mp.mpf(1) / (3 * mp.mpf(1e-300)) / (mp.mpf('0.25') * 4 / 3)
        gap = mp_quantile(p=0.9) + mp.mpf(1e160) * mp.sqrt(3)
        exact = float(gap ** 2 / (2 * r2))
    assert result.feasible
    assert rel(result.e_min, exact) < 1e-12


@pytest.mark.parametrize('energy', [1.0, 100.0, 1e3, 1e4, 1e300])
def test_probability_at_huge_energy_matches_50_digits_or_underflows_to_exact_zero(energy):
    result = Solver(Model.create(**drone())).probability_at_energy(energy, p0=0.7)
    finite_record(result)
    with mp.workdps(DPS):
        shift = mp.sqrt(2 * mp.mpf(energy) * mp.mpf('0.25'))
        z0 = mp_quantile(p=0.7)
        pairs = ((result.q1_max, mp.ncdf(-(z0 + shift))), (result.p1_min, mp.ncdf(z0 - shift)))
        for value, exact in pairs:
            if exact < mp.mpf(2) ** -1075:
                assert value == 0.0
            else:
                assert rel(value, float(exact)) < tail_cdf_tolerance(float(z0 + shift))
    assert abs(result.p1_max + result.q1_max - 1.0) <= 1e-15
    assert abs(result.p1_min + result.q1_min - 1.0) <= 1e-15


# -- sample times that divide T only approximately ------------------------------------

@pytest.mark.parametrize('offset', [-0.99e-9, 0.5e-9, 0.99e-9])
@pytest.mark.parametrize('rate', [-1.0, 2.0])
def test_sample_time_within_the_step_tolerance_is_answered_for_n_dt(rate, offset):
    horizon, steps = 10.0, 10
    dt = horizon / steps * (1 + offset)
    plant = {'A': [[rate, 1.0], [0.0, -0.5]], 'B': [[0.0], [1.0]], 'Sigma': np.diag([1.0, 2.0]),
             'horizon': horizon, 'w': [1.0, 0.3]}
    solver = solver_of(plant, sample_time=dt)
    result = solver.min_energy(p1=0.9, p0=0.3)
    check_energy(result)
    assert result.steps == steps
    sampled = solver.cache.sampled(horizon, dt)
    A = np.asarray(plant['A'])
    # The chain is discretized with T / N (the given dt is within STEP_RTOL of it) ...
    A_d, B_d, Sigma_d = mp_chain(A, np.asarray(plant['B']), plant['Sigma'], horizon / steps)
    assert sampled.chain.sample_time == horizon / steps
    assert rel_fro(sampled.V_N, recursion_gramian(A_d, Sigma_d, steps)) < TOLERANCE['sampled']
    # ... so that V_N is V_T, whatever the offset.
    V_T = solver.cache.horizon(horizon).V
    assert rel_fro(sampled.V_N, V_T) < 1e-12


@pytest.mark.parametrize('offset', [1.01e-9, -1.01e-9, 2e-9])
def test_sample_time_beyond_the_step_tolerance_is_refused(offset):
    assert STEP_RTOL == 1e-9
    plant = dict(drone(), sample_time=0.1 * (1 + offset))
    expect_refusal(lambda: Model.create(**plant), 'sample_time', 'not an integer multiple')
    solver = Solver(Model.create(**drone()))
    expect_refusal(lambda: solver.plan(p1=0.9, sample_time=0.1 * (1 + offset)), 'sample_time',
                   'not an integer multiple')


# -- tiny sample time --------------------------------------------------------------------

def test_million_steps_match_the_closed_forms():
    dt, sigma2, M = 1e-6, 0.25, 4.0
    solver = Solver(Model.create(**drone(), sample_time=dt))
    result = solver.min_energy(p1=0.9, p0=0.7)
    check_energy(result)
    assert result.steps == 10 ** 6
    T = 1.0
    sampled = solver.cache.sampled(T, dt)
    V_T = sigma2 * np.array([[T + T ** 3 / 3, T ** 2 / 2], [T ** 2 / 2, T]])
    assert rel_fro(sampled.V_N, V_T) < TOLERANCE['tiny_dt']
    # w^T W_zoh w = dt^3 sum_{j<N} (j + 1/2)^2 / M = (T^3 / 3 - T dt^2 / 12) / M.
    w_zoh = (T ** 3 / 3 - T * dt ** 2 / 12) / M
    assert rel(float(sampled.W_zoh[0, 0]), w_zoh) < TOLERANCE['tiny_dt']
    gap = mp_quantile(p=0.9) - mp_quantile(p=0.7)
    r2_zoh = w_zoh / (sigma2 * (T + T ** 3 / 3))
    assert rel(result.e_min_zoh, mp_energy(gap, r2_zoh)) < TOLERANCE['tiny_dt']
    assert rel(result.e_min, mp_energy(gap, 0.25)) < TOLERANCE['tiny_dt']
    for mode in ('zoh', 'discrete'):
        plan = solver.plan(p1=0.9, p0=0.7, mode=mode)
        assert plan.u.shape == (10 ** 6, 1) and np.isfinite(plan.u).all()
        assert rel(plan.energy, plan.e_min) < TOLERANCE['plan']
        assert rel(plan.shift, plan.target_shift) < TOLERANCE['plan']


def test_sampled_gramians_match_the_plain_recursion():
    rng = np.random.default_rng(12)
    n, steps, horizon = 3, 3000, 3.0
    A = rng.standard_normal((n, n)) * 0.7
    B = rng.standard_normal((n, 2))
    Sigma = spd(rng, n, condition=1e3)[0]
    dt = horizon / steps
    solver = solver_of({'A': A, 'B': B, 'Sigma': Sigma, 'horizon': horizon,
                        'w': rng.standard_normal(n), 'sample_time': dt})
    sampled = solver.cache.sampled(horizon, dt)
    A_d, B_d, Sigma_d = reference_chain(A, B, Sigma, dt)
    M = B.T @ np.linalg.solve(Sigma, B)
    q_zoh = B_d @ np.linalg.pinv(M) @ B_d.T / dt
    references = (recursion_gramian(A_d, Sigma_d, steps),
                  recursion_gramian(A_d, 0.5 * (q_zoh + q_zoh.T), steps),
                  recursion_gramian(A_d, dense_gram_weight(B_d, Sigma_d), steps))
    for value, reference in zip((sampled.V_N, sampled.W_zoh, sampled.W_discrete), references):
        assert rel_fro(value, reference) < TOLERANCE['sampled']
    check_energy(solver.min_energy(p1=0.9))


# -- property: an answer or a ModelError, never a NaN ----------------------------------

@st.composite
def hostile_models(draw):
    """Random ill-conditioned plants: stiff, unstable, rank-deficient B, cond(Sigma) <= 1e14."""
    n = draw(st.integers(1, 4))
    m = draw(st.integers(1, 3))
    seed = draw(st.integers(0, 2 ** 32 - 1))
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n)) * 10.0 ** draw(st.floats(-2, 3))
    A = A + draw(st.floats(-3, 2)) * 10.0 ** draw(st.floats(-2, 2)) * np.eye(n)
    rank = draw(st.integers(1, min(n, m)))
    B = (rng.integers(-3, 4, (n, rank)) @ rng.integers(-2, 3, (rank, m))).astype(float)
    if not B.any():
        B[0, 0] = 1.0
    B = B * 10.0 ** draw(st.floats(-3, 3))
    condition = 10.0 ** draw(st.floats(0, 14))
    Sigma = spd(rng, n, condition=condition, scale=10.0 ** draw(st.floats(-8, 8)))[0]
    horizon = 10.0 ** draw(st.floats(-2, 1.3))
    steps = draw(st.one_of(st.none(), st.integers(1, 500)))
    P0 = None
    if draw(st.booleans()):
        L = rng.standard_normal((n, n))
        P0 = L @ L.T * 10.0 ** draw(st.floats(-3, 3))
    return {'A': A, 'B': B, 'Sigma': Sigma, 'horizon': horizon, 'w': rng.standard_normal(n),
            'x0': rng.standard_normal(n) * 10.0 ** draw(st.floats(-3, 3)), 'P0': P0,
            'threshold': draw(st.floats(-10, 10)),
            'sample_time': None if steps is None else horizon / steps}


PROBABILITIES = st.one_of(st.floats(1e-300, 1e-3), st.floats(1e-3, 1 - 1e-3),
                          st.floats(1 - 1e-3, 1 - 1e-15)).filter(lambda p: 0.0 < p < 1.0)


def check_every_answer(plant, p1, complement, log_energy, mode):
    """
    Ask every query of one plant; assert each answer is a ModelError or meets its contract.

    Returns
    -------
    str or None
        The refusal's ``field: reason`` when the plant was refused, else None.

    """
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', RuntimeWarning)
        try:
            solver = solver_of(plant)
            snr = solver.snr()
            result = solver.min_energy(**{'q1' if complement else 'p1': p1})
            reach = solver.probability_at_energy(10.0 ** log_energy)
        except ModelError as error:
            assert error.field and error.reason
            return str(error)
        try:
            plan = solver.plan(p1=p1, mode=mode) if plant['sample_time'] else None
        except ModelError as error:
            # Only an unreachable direction may stop a plan the other queries answered.
            assert error.field == 'w' and 'not reachable' in error.reason, str(error)
            plan = None
    finite_record(snr)
    assert snr.r2 >= 0.0 and snr.w_v_w > 0.0
    check_energy(result)
    finite_record(reach)
    assert reach.r2 >= 0.0 and reach.z_shift >= 0.0
    for p, q in ((reach.p1_max, reach.q1_max), (reach.p1_min, reach.q1_min)):
        assert 0.0 <= p <= 1.0 and abs(p + q - 1.0) <= 1e-15
    assert reach.p1_min <= reach.p0 <= reach.p1_max
    if plan is not None:
        finite_record(plan)
        assert np.isfinite(plan.u).all() and plan.energy >= 0.0 and plan.e_min >= 0.0
    return None


@settings(max_examples=60, deadline=None, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(hostile_models(), PROBABILITIES, st.booleans(), st.floats(-3, 3),
       st.sampled_from(['zoh', 'discrete']))
def test_every_answer_is_finite_or_a_model_error(plant, p1, complement, log_energy, mode):
    check_every_answer(plant, p1, complement, log_energy, mode)


@pytest.mark.slow
def test_edge_sweep(run_args):
    """The long sweep of tools/edge_cases.py: every class, more sizes and seeds."""
    from support import edge_sweep
    assert edge_sweep.main(sys.modules[__name__], run_args('edge')) == 0
