"""
Property-based tests of the engine on random small well-posed plants.

Every engine number is compared with an independent computation: Gramians and
energies by adaptive quadrature (scipy.integrate.quad_vec) of the defining
integrals, discrete sums by explicit matrix powers or the plain O(N)
recursion, and minima by the closed form of a quadratic programme with one
linear constraint.
"""

import math

from hypothesis import assume, given, HealthCheck, settings, strategies as st
import mpmath
import numpy as np
import pytest
from qeelgs_ros.engine import control, discretize, equality, gramians, Model, Solver
import scipy.integrate
import scipy.linalg
from scipy.special import ndtr, ndtri
import support.reference as mpr

SETTINGS = settings(max_examples=60, deadline=None, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
FAST = settings(max_examples=80, deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow])


def approx(expected, rel=0.0, abs=0.0):  # noqa: A002 (same keyword as pytest.approx)
    """``pytest.approx`` without its default absolute tolerance of 1e-12."""
    return pytest.approx(expected, rel=rel, abs=abs)


# -- independent reference computations ------------------------------------------------

def quad(integrand, a, b):
    """Adaptive Gauss-Kronrod integral of an array-valued function."""
    value, _ = scipy.integrate.quad_vec(integrand, a, b, epsabs=0.0, epsrel=1e-12,
                                        norm='max', limit=400)
    return value


def gram_by_quadrature(A, Q, horizon):
    """``int_0^T e^{A s} Q e^{A^T s} ds`` by quadrature."""
    def integrand(s):
        E = scipy.linalg.expm(A * s)
        return E @ Q @ E.T
    return quad(integrand, 0.0, horizon)


def effort_weight(B, Sigma, R=None):
    """``M = B^T Sigma^-1 B`` (or R), formed by a linear solve."""
    if R is not None:
        return np.array(R, dtype=float)
    M = B.T @ np.linalg.solve(Sigma, B)
    return 0.5 * (M + M.T)


def zoh_reference(A, B, Sigma, dt):
    """``(A_d, B_d, Sigma_d)`` with B_d and Sigma_d integrated by quadrature."""
    A_d = scipy.linalg.expm(A * dt)
    B_d = quad(lambda s: scipy.linalg.expm(A * s) @ B, 0.0, dt)
    Sigma_d = gram_by_quadrature(A, Sigma, dt)
    return A_d, B_d, 0.5 * (Sigma_d + Sigma_d.T)


def shift_rows(A_d, B_d, w, steps):
    """Rows ``c_k = B_d^T (A_d^T)^{N-1-k} w``: the shift is ``sum_k c_k . U_k``."""
    return np.stack([B_d.T @ np.linalg.matrix_power(A_d.T, steps - 1 - k) @ w
                     for k in range(steps)])


def quadratic_energy(U, weight):
    """``1/2 sum_k U_k^T weight U_k``."""
    return 0.5 * float(np.einsum('ki,ij,kj->', U, weight, U))


def rel_err(x, y):
    """Relative difference of two arrays in the max norm."""
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    scale = max(float(np.abs(y).max()), float(np.abs(x).max()), 1e-300)
    return float(np.abs(x - y).max()) / scale


# -- strategies ------------------------------------------------------------------------

def random_spd(rng, size, low, high):
    """Return a random SPD matrix with eigenvalues in [low, high], exactly symmetric."""
    Q, _ = np.linalg.qr(rng.normal(size=(size, size)))
    S = (Q * rng.uniform(low, high, size)) @ Q.T
    return 0.5 * (S + S.T)


@st.composite
def plants(draw, weighted=False, max_n=4, max_m=3):
    """
    Draw a random small well-posed plant, horizon, direction and step count.

    A has spectral abscissa in [-3, 1], Sigma eigenvalues in [0.2, 2], T in [0.2, 3].
    """
    n = draw(st.integers(1, max_n))
    m = draw(st.integers(1, max_m))
    rng = np.random.default_rng(draw(st.integers(0, 2 ** 32 - 1)))
    abscissa = draw(st.floats(-3.0, 1.0))
    horizon = draw(st.floats(0.2, 3.0))
    steps = draw(st.integers(1, 40))
    G = rng.uniform(-1.5, 1.5, (n, n))
    A = G + (abscissa - float(np.linalg.eigvals(G).real.max())) * np.eye(n)
    B = rng.uniform(-2.0, 2.0, (n, m))
    Sigma = random_spd(rng, n, 0.2, 2.0)
    w = rng.normal(size=n)
    assume(np.linalg.norm(w) > 0.2)
    plant = {'A': A, 'B': B, 'Sigma': Sigma, 'horizon': horizon, 'w': w}
    if weighted:
        plant['R'] = random_spd(rng, m, 0.3, 3.0)
    return plant, steps


probabilities = st.floats(0.01, 0.99)


def separated(p0, p1, gap=0.05):
    """Whether the quantiles of p0 and p1 differ by at least ``gap``."""
    return abs(float(ndtri(p1) - ndtri(p0))) >= gap


def well_reachable(solver, floor=1e-6):
    """Skip plants whose direction is nearly unreachable (ill-posed, not a test subject)."""
    snr = solver.snr()
    assume(snr.reachable and snr.r2 > floor)
    return snr


# -- the continuous matched filter ------------------------------------------------------

@SETTINGS
@given(plants(weighted=True), probabilities, probabilities, st.booleans())
def test_matched_filter_attains_min_energy(case, p0, p1, weighted):
    plant, _ = case
    assume(separated(p0, p1))
    if not weighted:
        plant = {key: value for key, value in plant.items() if key != 'R'}
    A, B, Sigma, T, w = plant['A'], plant['B'], plant['Sigma'], plant['horizon'], plant['w']
    solver = Solver(Model.create(**plant))
    well_reachable(solver)
    result = solver.min_energy(p1=p1, p0=p0)
    control_law = solver.matched_filter(p1=p1, p0=p0)
    M = effort_weight(B, Sigma, plant.get('R'))

    def integrand(t):
        u = control_law.at([t])[0]
        costate = scipy.linalg.expm(A.T * (T - t)) @ w
        return np.array([0.5 * u @ M @ u, costate @ B @ u])

    energy, shift = quad(integrand, 0.0, T)
    V = gram_by_quadrature(A, Sigma, T)
    W = gram_by_quadrature(A, B @ scipy.linalg.pinvh(M, rtol=1e-10) @ B.T, T)
    v = w @ V @ w
    gap = float(ndtri(p1) - ndtri(p0))
    # The control realizes the quantile shift with exactly the closed-form energy.
    assert shift == approx(gap * math.sqrt(v), rel=1e-8)
    assert energy == approx(gap ** 2 * v / (2.0 * (w @ W @ w)), rel=1e-8)
    assert result.e_min == approx(energy, rel=1e-8)
    assert result.r2 == approx((w @ W @ w) / v, rel=1e-8)
    assert control_law.energy == approx(energy, rel=1e-8)


@SETTINGS
@given(plants(), probabilities, probabilities, st.integers(0, 2 ** 32 - 1))
def test_matched_filter_is_minimal_among_equal_shift_inputs(case, p0, p1, seed):
    plant, _ = case
    assume(separated(p0, p1))
    A, B, Sigma, T, w = plant['A'], plant['B'], plant['Sigma'], plant['horizon'], plant['w']
    solver = Solver(Model.create(**plant))
    well_reachable(solver)
    result = solver.min_energy(p1=p1, p0=p0)
    control_law = solver.matched_filter(p1=p1, p0=p0)
    M = effort_weight(B, Sigma)
    coef = np.random.default_rng(seed).normal(size=(2, 4, B.shape[1]))

    def smooth(t):
        phase = np.pi * t / T * np.arange(4)
        return np.cos(phase) @ coef[0] + np.sin(phase + 0.3) @ coef[1]

    def kernel(t):
        # The terminal shift of an input f is int kernel(t) . f(t) dt.
        return B.T @ scipy.linalg.expm(A.T * (T - t)) @ w

    def inner_products(t):
        u, s, k = control_law.at([t])[0], smooth(t), kernel(t)
        return np.array([s @ M @ u, u @ M @ u, k @ s, k @ k])

    s_u, u_u, k_s, k_k = quad(inner_products, 0.0, T)
    m_orthogonal = s_u / u_u     # smooth - m_orthogonal u* is M-orthogonal to u*
    zero_shift = k_s / k_k       # smooth - zero_shift kernel moves no terminal mean

    def integrand(t):
        u, s, k = control_law.at([t])[0], smooth(t), kernel(t)
        first = u + s - m_orthogonal * u
        second = u + s - zero_shift * k
        extra = s - zero_shift * k
        return np.array([k @ first, k @ second, 0.5 * second @ M @ second,
                         0.5 * extra @ M @ extra, u @ M @ extra])

    shift_first, shift_second, energy, extra, cross = quad(integrand, 0.0, T)
    # Adding an input M-orthogonal to u* leaves the terminal shift unchanged ...
    assert shift_first == approx(result.shift, rel=1e-7)
    assert shift_second == approx(result.shift, rel=1e-7)
    # ... so every zero-shift perturbation is M-orthogonal to u* and only adds energy.
    assert abs(cross) <= 1e-7 * math.sqrt(4.0 * result.e_min * extra) + 1e-12 * result.e_min
    assert energy >= result.e_min * (1.0 - 1e-9)
    assert energy - result.e_min == approx(extra, rel=1e-6, abs=1e-9 * result.e_min)
    if extra > 1e-6 * result.e_min:
        assert energy > result.e_min


# -- sampled (ZOH) plans ---------------------------------------------------------------

def _plan_reference(plant, steps, mode):
    A, B, Sigma, T, w = plant['A'], plant['B'], plant['Sigma'], plant['horizon'], plant['w']
    dt = T / steps
    A_d, B_d, Sigma_d = zoh_reference(A, B, Sigma, dt)
    if mode == 'zoh':
        weight = dt * effort_weight(B, Sigma, plant.get('R'))
    else:
        weight = B_d.T @ np.linalg.solve(Sigma_d, B_d)
        weight = 0.5 * (weight + weight.T)
    return dt, shift_rows(A_d, B_d, w, steps), weight


@SETTINGS
@given(plants(weighted=True), probabilities, probabilities,
       st.sampled_from(['zoh', 'discrete']), st.booleans())
def test_zoh_plan_attains_its_metric_minimum(case, p0, p1, mode, weighted):
    plant, steps = case
    assume(separated(p0, p1))
    if not weighted:
        plant = {key: value for key, value in plant.items() if key != 'R'}
    dt = plant['horizon'] / steps
    solver = Solver(Model.create(**plant, sample_time=dt))
    well_reachable(solver)
    _, rows, weight = _plan_reference(plant, steps, mode)
    pseudo = scipy.linalg.pinvh(weight, rtol=1e-10)
    capacity = float(np.einsum('ki,ij,kj->', rows, pseudo, rows))
    assume(capacity > 1e-8 * float(np.abs(rows).max()) ** 2 * np.abs(pseudo).max())
    plan = solver.plan(p1=p1, p0=p0, mode=mode)
    energy_result = solver.min_energy(p1=p1, p0=p0)
    target = energy_result.z_gap * math.sqrt(energy_result.w_v_w)
    closed_form = target ** 2 / (2.0 * capacity)

    assert plan.u.shape == (steps, plant['B'].shape[1])
    assert float(np.sum(rows * plan.u)) == approx(target, rel=1e-8)
    assert quadratic_energy(plan.u, weight) == approx(closed_form, rel=1e-7)
    assert plan.e_min == approx(closed_form, rel=1e-7)
    assert plan.energy == approx(plan.e_min, rel=1e-9)
    assert plan.shift == approx(target, rel=1e-9)
    assert plan.target_shift == approx(target, rel=1e-12)
    reported = energy_result.e_min_zoh if mode == 'zoh' else energy_result.e_min_discrete
    assert reported == approx(plan.e_min, rel=1e-9)


@SETTINGS
@given(plants(), probabilities, probabilities, st.sampled_from(['zoh', 'discrete']),
       st.integers(0, 2 ** 32 - 1))
def test_zoh_plan_beats_every_equal_shift_sequence(case, p0, p1, mode, seed):
    plant, steps = case
    assume(separated(p0, p1))
    dt = plant['horizon'] / steps
    solver = Solver(Model.create(**plant, sample_time=dt))
    well_reachable(solver)
    plan = solver.plan(p1=p1, p0=p0, mode=mode)
    _, rows, weight = _plan_reference(plant, steps, mode)
    U = plan.u
    optimum = quadratic_energy(U, weight)
    noise = np.random.default_rng(seed).normal(size=U.shape) * float(np.abs(U).max())
    # Remove the part of the perturbation that would move the terminal mean.
    D = noise - float(np.sum(rows * noise)) / float(np.sum(rows * rows)) * rows
    assert abs(float(np.sum(rows * D))) <= 1e-9 * abs(float(np.sum(rows * U)))
    extra = quadratic_energy(D, weight)
    cross = float(np.einsum('ki,ij,kj->', U, weight, D))
    # First-order optimality: no zero-shift direction lowers the energy.  (With singular M
    # the zero-shift directions may all be free of cost: then extra is 0 up to rounding.)
    rounding = 1e-12 * np.linalg.norm(U) * np.linalg.norm(weight) * np.linalg.norm(noise)
    assert abs(cross) <= 1e-7 * math.sqrt(4.0 * optimum * max(extra, 0.0)) + rounding
    for scale in (1.0, -1.0, 1e-3, -1e-3):
        perturbed = quadratic_energy(U + scale * D, weight)
        assert perturbed >= optimum * (1.0 - 1e-10)
        if extra * scale ** 2 > 1e-6 * optimum:
            assert perturbed > optimum


# -- how E_min scales ------------------------------------------------------------------

@SETTINGS
@given(plants(weighted=True), probabilities, probabilities, st.floats(0.2, 5.0))
def test_min_energy_scales_as_inverse_snr(case, p0, p1, c):
    plant, _ = case
    assume(separated(p0, p1))
    unweighted = {k: v for k, v in plant.items() if k != 'R'}

    def energy(**changes):
        solver = Solver(Model.create(**dict(plant, **changes)))
        well_reachable(solver, 1e-8)
        return solver.min_energy(p1=p1, p0=p0)

    def energy_m(**changes):
        solver = Solver(Model.create(**dict(unweighted, **changes)))
        well_reachable(solver, 1e-8)
        return solver.min_energy(p1=p1, p0=p0)

    half_gap2 = 0.5 * float(ndtri(p1) - ndtri(p0)) ** 2
    base = energy()
    assert base.e_min * base.r2 == approx(half_gap2, rel=1e-10)
    # With a fixed weight R: R -> cR, B -> cB and Sigma -> c Sigma move R^2 and E_min.
    scaled_r = energy(R=c * plant['R'])
    assert scaled_r.e_min == approx(c * base.e_min, rel=1e-9)
    assert scaled_r.r2 == approx(base.r2 / c, rel=1e-9)
    scaled_b = energy(B=c * plant['B'])
    assert scaled_b.r2 == approx(c ** 2 * base.r2, rel=1e-9)
    assert scaled_b.e_min == approx(base.e_min / c ** 2, rel=1e-9)
    scaled_sigma = energy(Sigma=c * plant['Sigma'])
    assert scaled_sigma.r2 == approx(base.r2 / c, rel=1e-9)
    assert scaled_sigma.e_min == approx(c * base.e_min, rel=1e-9)
    for result in (scaled_r, scaled_b, scaled_sigma):
        assert result.e_min * result.r2 == approx(half_gap2, rel=1e-10)
    # With M = B^T Sigma^-1 B (a KL divergence) both scalings leave R^2 and E_min unchanged.
    kl = energy_m()
    for result in (energy_m(B=c * plant['B']), energy_m(Sigma=c * plant['Sigma'])):
        assert result.r2 == approx(kl.r2, rel=1e-9)
        assert result.e_min == approx(kl.e_min, rel=1e-9)
    assert kl.e_min * kl.r2 == approx(half_gap2, rel=1e-10)


# -- Gramians --------------------------------------------------------------------------

@SETTINGS
@given(plants())
def test_sampled_noise_gramian_equals_continuous_for_every_step_count(case):
    plant, steps = case
    A, B, Sigma, T = plant['A'], plant['B'], plant['Sigma'], plant['horizon']
    V_T = gramians.gramian(A, Sigma, T)
    assert rel_err(V_T, gram_by_quadrature(A, Sigma, T)) < 1e-9
    for count in sorted({1, 2, 3, 7, steps, 64, 1000}):
        chain = discretize.discretize_zoh(A, B, Sigma, T / count)
        power, (V_N,) = gramians.discrete_gramians(chain.A_d, [chain.Sigma_d], count)
        assert rel_err(V_N, V_T) < 1e-10, count
        assert rel_err(power, scipy.linalg.expm(A * T)) < 1e-10, count


@FAST
@given(st.integers(1, 4), st.integers(1, 200), st.integers(0, 2 ** 32 - 1),
       st.floats(0.3, 1.2))
def test_discrete_gramian_doubling_equals_plain_recursion(n, steps, seed, radius):
    rng = np.random.default_rng(seed)
    F = rng.normal(size=(n, n))
    F *= radius / max(float(np.abs(np.linalg.eigvals(F)).max()), 1e-3)
    Qs = [random_spd(rng, n, 0.1, 2.0), np.outer(rng.normal(size=n), rng.normal(size=n))]
    Qs[1] = Qs[1] + Qs[1].T
    power, grams = gramians.discrete_gramians(F, Qs, steps)
    for Q, gram in zip(Qs, grams):
        plain = np.zeros((n, n))
        for _ in range(steps):
            plain = Q + F @ plain @ F.T
        assert rel_err(gram, plain) < 1e-11
        assert rel_err(gramians.discrete_gramian(F, Q, steps), plain) < 1e-11
    assert rel_err(power, np.linalg.matrix_power(F, steps)) < 1e-11


@FAST
@given(st.integers(1, 4), st.integers(1, 150), st.integers(0, 2 ** 32 - 1))
def test_adjoint_sequence_equals_matrix_powers(n, count, seed):
    rng = np.random.default_rng(seed)
    F = rng.normal(size=(n, n))
    F /= max(float(np.abs(np.linalg.eigvals(F)).max()), 1e-3)
    seed_vector = rng.normal(size=n)
    rows = control.adjoint_sequence(F, seed_vector, count)
    expected = np.stack([np.linalg.matrix_power(F.T, count - 1 - k) @ seed_vector
                         for k in range(count)])
    assert rows.shape == (count, n)
    assert rel_err(rows, expected) < 1e-11


# -- the inverse query and signs of the gap ---------------------------------------------

@SETTINGS
@given(plants(), probabilities, st.floats(-8.0, 1.0))
def test_probability_at_energy_inverts_min_energy(case, p0, log_energy):
    plant, _ = case
    solver = Solver(Model.create(**plant))
    snr = well_reachable(solver)
    budget = 10.0 ** log_energy
    reach = math.sqrt(2.0 * budget * snr.r2)
    z0 = float(ndtri(p0))
    assume(abs(z0) + reach < 8.0)
    result = solver.probability_at_energy(budget, p0=p0)
    assert result.p1_max + result.q1_max == approx(1.0, abs=1e-15)
    assert result.p1_min + result.q1_min == approx(1.0, abs=1e-15)
    # Quantiles taken from whichever of p and q is the small one.
    z_high = -float(ndtri(result.q1_max)) if result.p1_max > 0.5 else float(ndtri(result.p1_max))
    z_low = -float(ndtri(result.q1_min)) if result.p1_min > 0.5 else float(ndtri(result.p1_min))
    assert z_high - z0 == approx(reach, rel=1e-7, abs=1e-12)
    assert z0 - z_low == approx(reach, rel=1e-7, abs=1e-12)
    up = solver.min_energy(q1=result.q1_max, p0=p0) if result.p1_max > 0.5 \
        else solver.min_energy(p1=result.p1_max, p0=p0)
    down = solver.min_energy(q1=result.q1_min, p0=p0) if result.p1_min > 0.5 \
        else solver.min_energy(p1=result.p1_min, p0=p0)
    assert up.e_min == approx(budget, rel=1e-6)
    assert down.e_min == approx(budget, rel=1e-6)


@SETTINGS
@given(plants(), probabilities, probabilities)
def test_lower_target_costs_the_mirrored_gap(case, p0, p1):
    plant, steps = case
    assume(separated(p0, p1))
    p_low, p_high = min(p0, p1), max(p0, p1)
    solver = Solver(Model.create(**plant, sample_time=plant['horizon'] / steps))
    well_reachable(solver)
    # The mirrored target, given by its complement when it is in the upper tail.
    z_mirror = float(2.0 * ndtri(p_high) - ndtri(p_low))
    mirror = {'q1': float(ndtr(-z_mirror))} if z_mirror > 0 else {'p1': float(ndtr(z_mirror))}
    down = solver.min_energy(p1=p_low, p0=p_high)
    up = solver.min_energy(p0=p_high, **mirror)
    reverse = solver.min_energy(p1=p_high, p0=p_low)
    assert down.z_gap < 0 < up.z_gap
    assert down.z_gap == approx(-up.z_gap, rel=1e-9)
    assert down.e_min == approx(up.e_min, rel=1e-8)
    assert down.e_min == approx(reverse.e_min, rel=1e-10)
    assert down.shift == approx(-reverse.shift, rel=1e-10)
    assert down.e_min == approx(
        float(ndtri(p_high) - ndtri(p_low)) ** 2 / (2 * down.r2), rel=1e-10)
    plan_down = solver.plan(p1=p_low, p0=p_high)
    plan_up = solver.plan(p0=p_high, **mirror)
    assert plan_down.shift < 0
    assert rel_err(plan_down.u, -plan_up.u) < 1e-8
    assert plan_down.energy == approx(plan_up.energy, rel=1e-8)


@SETTINGS
@given(plants(), probabilities, st.sampled_from(['zoh', 'discrete']))
def test_equal_probabilities_cost_nothing(case, p, mode):
    plant, steps = case
    solver = Solver(Model.create(**plant, sample_time=plant['horizon'] / steps))
    result = solver.min_energy(p1=p, p0=p)
    assert result.e_min == 0.0
    assert result.z_gap == 0.0
    assert result.shift == 0.0
    assert result.feasible
    plan = solver.plan(p1=p, p0=p, mode=mode)
    assert plan.u.shape == (steps, plant['B'].shape[1])
    assert not plan.u.any()
    assert plan.energy == 0.0 and plan.e_min == 0.0 and plan.shift == 0.0
    times = np.linspace(0.0, plant['horizon'], 7)
    assert not solver.matched_filter(p1=p, p0=p).at(times).any()


@SETTINGS
@given(plants(), probabilities, probabilities)
def test_probability_or_its_complement_give_the_same_answer(case, p0, p1):
    plant, _ = case
    solver = Solver(Model.create(**plant))
    well_reachable(solver)
    by_p = solver.min_energy(p1=p1, p0=p0)
    by_q = solver.min_energy(q1=1.0 - p1, q0=1.0 - p0)
    mixed = solver.min_energy(p1=p1, q0=1.0 - p0)
    both = solver.min_energy(p1=p1, q1=1.0 - p1, p0=p0, q0=1.0 - p0)
    for other in (by_q, mixed, both):
        assert other.z_gap == approx(by_p.z_gap, abs=1e-12)
        assert other.e_min == approx(by_p.e_min, rel=1e-9, abs=1e-20)
        assert other.p1 == approx(p1, abs=1e-15)
        assert other.q1 == approx(1.0 - p1, abs=1e-15)


@FAST
@given(st.floats(-15.0, -1.0), st.booleans())
def test_both_given_uses_the_precise_tail(log_tail, upper):
    # p1 and q1 both given (consistent to 1e-12): the answer is that of the small one alone.
    tail = 10.0 ** log_tail
    solver = Solver(Model.create(A=[[-0.5]], B=[[1.0]], Sigma=[[1.0]], horizon=1.0, w=[1.0]))
    alone = solver.min_energy(q1=tail, p0=0.5) if upper else solver.min_energy(p1=tail, p0=0.5)
    both = solver.min_energy(p1=1.0 - tail, q1=tail, p0=0.5) if upper \
        else solver.min_energy(p1=tail, q1=1.0 - tail, p0=0.5)
    assert both.z_gap == approx(alone.z_gap, rel=1e-14)
    exact = float(_mp_quantile(equality.Probability.from_q(tail) if upper
                               else equality.Probability.from_p(tail)))
    assert both.z_gap == approx(exact, rel=1e-12)


def _mp_quantile(prob):
    """``Phi^-1`` of the exactly given representation (p or q) of a Probability, 50 digits."""
    if prob.exact == 'q':
        return mpr.quantile(q=prob.q)
    return mpr.quantile(p=prob.p)


def _represent(value, kind):
    if kind == 'q':
        return equality.Probability.from_q(1.0 - value)
    return equality.Probability.from_p(value)


steps_apart = st.one_of(
    st.integers(-5000, 5000).filter(bool).map(lambda k: ('ulps', k)),
    st.floats(-0.4, 0.4).filter(lambda d: abs(d) > 1e-14).map(lambda d: ('apart', d)))


@FAST
@given(st.floats(1e-9, 1.0 - 1e-9), steps_apart, st.sampled_from(['p', 'q']),
       st.sampled_from(['p', 'q']))
def test_quantile_gap_is_antisymmetric_and_accurate(p, step, first, second):
    kind, amount = step
    other = p + amount * float(np.spacing(p)) if kind == 'ulps' else p + amount
    assume(0.0 < other < 1.0)
    start, end = _represent(p, first), _represent(other, second)
    assume(start.z != end.z)  # equal rounded quantiles: see test_distinct_probabilities_...
    gap = equality.quantile_gap(start, end)
    assert equality.quantile_gap(end, start) == approx(-gap, rel=1e-10, abs=1e-300)
    with mpmath.workdps(50):
        exact = float(_mp_quantile(end) - _mp_quantile(start))
    assert gap == approx(exact, rel=1e-10, abs=1e-300)


def _tail_pair(log_small, log_step, upper, lower_first):
    small = 10.0 ** log_small
    other = small * (1.0 + 10.0 ** log_step)
    make = equality.Probability.from_q if upper else equality.Probability.from_p
    start, end = make(small), make(other)
    return (end, start) if lower_first else (start, end)


@FAST
@given(st.floats(-280.0, -2.0), st.floats(-14.0, -1.0), st.booleans(), st.booleans())
def test_quantile_gap_in_the_far_tails(log_small, log_step, upper, lower_first):
    # Tail probabilities given exactly (p in the lower tail, q in the upper one) and apart by
    # a relative step from 1e-14 to 0.1: the gap must keep its relative accuracy.
    start, end = _tail_pair(log_small, log_step, upper, lower_first)
    assume(start.z != end.z)  # equal rounded quantiles: see test_distinct_probabilities_...
    gap = equality.quantile_gap(start, end)
    with mpmath.workdps(50):
        exact = float(_mp_quantile(end) - _mp_quantile(start))
    assert gap == approx(exact, rel=1e-9, abs=1e-300)
    assert equality.quantile_gap(end, start) == approx(-gap, rel=1e-10, abs=1e-300)


@pytest.mark.parametrize('log_small, log_step', [(-295.0, -12.0), (-292.0, -10.0),
                                                 (-300.0, -8.0)])
@pytest.mark.parametrize('upper', [False, True])
def test_quantile_gap_beyond_1e_290(log_small, log_step, upper):
    start, end = _tail_pair(log_small, log_step, upper, False)
    gap = equality.quantile_gap(start, end)
    with mpmath.workdps(50):
        exact = float(_mp_quantile(end) - _mp_quantile(start))
    assert gap == approx(exact, rel=1e-9)


@pytest.mark.parametrize('p, other', [(0.1, float(np.nextafter(0.1, 1.0))),
                                      (1e-3, float(np.nextafter(1e-3, 0.0))),
                                      (1e-25, 1e-25 * (1.0 + 1e-14))])
def test_distinct_probabilities_have_a_nonzero_gap(p, other):
    start, end = equality.Probability.from_p(p), equality.Probability.from_p(other)
    with mpmath.workdps(50):
        exact = float(_mp_quantile(end) - _mp_quantile(start))
    assert equality.quantile_gap(start, end) == approx(exact, rel=1e-6)


# -- reusing Gramians ------------------------------------------------------------------

def _same(a, b):
    for name in ('e_min', 'r2', 'z_gap', 'beta', 'shift', 'w_wc_w', 'w_v_w', 'p0', 'q0',
                 'e_min_zoh', 'e_min_discrete'):
        x, y = getattr(a, name), getattr(b, name)
        assert x == approx(y, rel=1e-12, abs=1e-300), name


@SETTINGS
@given(plants(), probabilities, st.integers(0, 2 ** 32 - 1))
def test_with_model_matches_a_fresh_solver(case, p1, seed):
    plant, steps = case
    n = plant['A'].shape[0]
    rng = np.random.default_rng(seed)
    dt = plant['horizon'] / steps
    first = Solver(Model.create(**plant, sample_time=dt))
    first.min_energy(p1=p1, p0=0.5)
    changed = Model.create(**dict(plant, w=rng.normal(size=n) + 0.1, x0=rng.normal(size=n),
                                  threshold=float(rng.normal()),
                                  P0=random_spd(rng, n, 0.01, 0.5)),
                           sample_time=dt)
    reused = first.with_model(changed)
    fresh = Solver(changed)
    assert reused.cache is first.cache
    z0 = -float(ndtri(fresh.min_energy(p1=0.5).q0))
    assume(abs(z0 - ndtri(p1)) > 1e-3)
    well_reachable(fresh)
    _same(reused.min_energy(p1=p1), fresh.min_energy(p1=p1))
    assert reused.snr().r2 == approx(fresh.snr().r2, rel=1e-12)
    assert reused.probability_at_energy(0.3).p1_max == approx(
        fresh.probability_at_energy(0.3).p1_max, rel=1e-12)
    assert rel_err(reused.plan(p1=p1).u, fresh.plan(p1=p1).u) < 1e-12
    # Baseline from the new initial state: Phi((w^T e^{AT} x0 - a) / sqrt(v)), v with P0.
    A, T = changed.A, changed.horizon
    costate = scipy.linalg.expm(A.T * T) @ changed.w
    v = changed.w @ gram_by_quadrature(A, changed.Sigma, T) @ changed.w \
        + costate @ changed.P0 @ costate
    z_ref = (costate @ changed.x0 - changed.threshold) / math.sqrt(v)
    assert reused.min_energy(p1=p1).p0 == approx(float(ndtr(z_ref)), rel=1e-9)
    # A changed plant must not reuse the Gramians.
    other = Model.create(**dict(plant, A=plant['A'] - 0.5 * np.eye(n)), sample_time=dt)
    moved = first.with_model(other)
    assert moved.cache is not first.cache
    _same(moved.min_energy(p1=p1, p0=0.5), Solver(other).min_energy(p1=p1, p0=0.5))
