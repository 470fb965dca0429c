"""
Engine numbers against closed forms and against independent solvers.

Double integrator (the drone altitude example, ERRATA 1 and 2), the scalar
Ornstein-Uhlenbeck process, Lyapunov equations for stable A, and the exact
zero-order hold of the double integrator.
"""

import math

import numpy as np
import pytest
from qeelgs_ros.engine import discretize, gramians, Model, Solver
import scipy.linalg
from scipy.special import ndtr, ndtri


def approx(expected, rel=0.0, abs=0.0):  # noqa: A002 (same keyword as pytest.approx)
    """``pytest.approx`` without its default absolute tolerance of 1e-12."""
    return pytest.approx(expected, rel=rel, abs=abs)


DOUBLE_INTEGRATOR = {'A': [[0.0, 1.0], [0.0, 0.0]], 'B': [[0.0], [1.0]]}


def drone(sigma=0.5, horizon=1.0, **extra):
    """Build the double integrator with Sigma = sigma^2 I and w = e1."""
    return Model.create(**DOUBLE_INTEGRATOR, Sigma=(sigma ** 2 * np.eye(2)).tolist(),
                        horizon=horizon, w=[1.0, 0.0], **extra)


def double_integrator_gramians(sigma, T):
    """``V_T`` and ``W_c`` of the double integrator with Sigma = sigma^2 I, M = 1/sigma^2."""
    V = sigma ** 2 * np.array([[T + T ** 3 / 3, T ** 2 / 2], [T ** 2 / 2, T]])
    W = sigma ** 2 * np.array([[T ** 3 / 3, T ** 2 / 2], [T ** 2 / 2, T]])
    return V, W


# -- double integrator -----------------------------------------------------------------

@pytest.mark.parametrize('T', [0.1, 0.5, 1.0, 2.0, 7.5])
@pytest.mark.parametrize('sigma', [0.05, 0.5, 3.0])
def test_double_integrator_snr(T, sigma):
    solver = Solver(drone(sigma, T))
    snr = solver.snr()
    V, W = double_integrator_gramians(sigma, T)
    assert snr.r2 == approx(T ** 2 / (3 + T ** 2), rel=1e-12)
    assert snr.w_v_w == approx(V[0, 0], rel=1e-12)
    assert snr.w_wc_w == approx(W[0, 0], rel=1e-12)
    grams = solver.cache.horizon(T)
    np.testing.assert_allclose(grams.V, V, rtol=1e-12, atol=1e-14 * sigma ** 2)
    np.testing.assert_allclose(grams.W, W, rtol=1e-12, atol=1e-14 * sigma ** 2)
    np.testing.assert_allclose(grams.transition, [[1.0, T], [0.0, 1.0]], rtol=1e-14, atol=1e-15)


@pytest.mark.parametrize('T', [0.25, 1.0, 3.0])
def test_double_integrator_matched_filter_closed_form(T):
    # u*(t) = beta M^-1 B^T e^{A^T (T-t)} e1 = beta sigma^2 (T - t).
    sigma = 0.5
    solver = Solver(drone(sigma, T))
    control_law = solver.matched_filter(p1=0.9, p0=0.7)
    gap = float(ndtri(0.9) - ndtri(0.7))
    V, W = double_integrator_gramians(sigma, T)
    beta = gap * math.sqrt(V[0, 0]) / W[0, 0]
    times = np.linspace(0.0, T, 11)
    expected = beta * sigma ** 2 * (T - times)
    np.testing.assert_allclose(control_law.at(times)[:, 0], expected, rtol=1e-11, atol=1e-13)
    np.testing.assert_allclose(control_law.at(times[::-1])[:, 0], expected[::-1], rtol=1e-11,
                               atol=1e-13)
    assert control_law.beta == approx(beta, rel=1e-12)
    # E = 1/2 int (beta sigma^2 (T-t))^2 / sigma^2 dt = beta^2 sigma^2 T^3 / 6.
    assert control_law.energy == approx(beta ** 2 * sigma ** 2 * T ** 3 / 6, rel=1e-12)


def test_errata_1_drone_numbers():
    result = Solver(drone()).min_energy(p1=0.9, p0=0.7)
    assert result.r2 == approx(0.25, rel=1e-13)
    assert result.e_min == approx(1.1465554336, abs=5e-11)
    assert result.w_wc_w == approx(1.0 / 12.0, rel=1e-13)
    assert result.w_v_w == approx(1.0 / 3.0, rel=1e-13)
    assert result.feasible


@pytest.mark.parametrize('dt, percent', [(0.2, 1.0), (0.5, 6.7)])
def test_errata_2_sampled_energy_is_above_continuous(dt, percent):
    result = Solver(drone(sample_time=dt)).min_energy(p1=0.9, p0=0.7)
    excess = 100.0 * (result.e_min_zoh / result.e_min - 1.0)
    assert round(excess, 1) == percent
    # Exact: W_zoh = sigma^2 (T^3/3 - T dt^2/12), so the ratio is 1 / (1 - dt^2 / (4 T^2)).
    assert result.e_min_zoh / result.e_min == approx(1.0 / (1.0 - dt ** 2 / 4.0), rel=1e-12)
    # For this plant M_d = B_d^T Sigma_d^-1 B_d = dt M, so both sampled metrics coincide.
    assert result.e_min_discrete == approx(result.e_min_zoh, rel=1e-11)


@pytest.mark.parametrize('T, steps', [(1.0, 1), (1.0, 3), (2.0, 8), (0.3, 30), (5.0, 250)])
@pytest.mark.parametrize('sigma', [0.1, 1.0])
def test_double_integrator_sampled_energy_closed_form(T, steps, sigma):
    dt = T / steps
    solver = Solver(drone(sigma, T, sample_time=dt))
    result = solver.min_energy(p1=0.8, p0=0.3)
    ratio = 1.0 / (1.0 - dt ** 2 / (4.0 * T ** 2))
    assert result.e_min_zoh == approx(ratio * result.e_min, rel=1e-11)
    plan = solver.plan(p1=0.8, p0=0.3)
    # Optimal ZOH level on [k dt, (k+1) dt) is proportional to the mean of T - t there.
    centres = T - (np.arange(steps) + 0.5) * dt
    level = plan.u[:, 0] / centres
    np.testing.assert_allclose(level, level[0], rtol=1e-10)
    assert plan.energy == approx(ratio * result.e_min, rel=1e-10)


def test_errata_4_and_5_random_initial_state_and_baseline_sign():
    x0, P0, a, T, sigma = [0.3, -0.8], [[0.2, 0.05], [0.05, 0.1]], 0.1, 1.5, 0.5
    solver = Solver(drone(sigma, T, x0=x0, P0=P0, threshold=a))
    result = solver.min_energy(p1=0.95)
    mean = x0[0] + T * x0[1]
    psi = np.array([[1.0, T], [0.0, 1.0]])
    v = sigma ** 2 * (T + T ** 3 / 3) + (psi @ np.array(P0) @ psi.T)[0, 0]
    assert result.w_v_w == approx(v, rel=1e-12)
    assert result.p0 == approx(float(ndtr((mean - a) / math.sqrt(v))), rel=1e-12)
    assert result.q0 == approx(float(ndtr((a - mean) / math.sqrt(v))), rel=1e-12)
    assert result.r2 == approx(sigma ** 2 * T ** 3 / 3 / v, rel=1e-12)


# -- scalar Ornstein-Uhlenbeck ------------------------------------------------------------

def ou_integral(a, T):
    """``int_0^T e^{-2 a s} ds``, accurate for a near 0 (expm1)."""
    if a == 0.0:
        return T
    return -math.expm1(-2.0 * a * T) / (2.0 * a)


@pytest.mark.parametrize('a', [-0.7, -1e-9, 0.0, 1e-9, 0.3, 2.0, 40.0])
@pytest.mark.parametrize('T', [0.2, 1.0, 4.0])
def test_ornstein_uhlenbeck_gramians(a, T):
    b, s = 1.7, 0.6
    model = Model.create(A=[[-a]], B=[[b]], Sigma=[[s ** 2]], horizon=T, w=[1.0])
    snr = Solver(model).snr()
    integral = ou_integral(a, T)
    assert snr.w_v_w == approx(s ** 2 * integral, rel=1e-12)
    # With M = b^2 / s^2 the controllability Gramian b^2 M^-1 int e^{-2as} equals V_T.
    assert snr.w_wc_w == approx(s ** 2 * integral, rel=1e-12)
    assert snr.r2 == approx(1.0, rel=1e-12)
    # An explicit weight R gives W_c = b^2 / R int e^{-2as}.
    r = 0.4
    weighted = Solver(model.replace(R=[[r]])).snr()
    assert weighted.w_wc_w == approx(b ** 2 / r * integral, rel=1e-12)
    assert weighted.r2 == approx(b ** 2 / (r * s ** 2), rel=1e-12)


@pytest.mark.parametrize('a, dt, steps', [(0.5, 0.1, 10), (3.0, 0.25, 4), (-0.4, 0.05, 40)])
def test_ornstein_uhlenbeck_zoh_closed_form(a, dt, steps):
    b, s = 1.3, 0.8
    chain = discretize.discretize_zoh(np.array([[-a]]), np.array([[b]]),
                                      np.array([[s ** 2]]), dt)
    assert chain.A_d[0, 0] == approx(math.exp(-a * dt), rel=1e-14)
    assert chain.B_d[0, 0] == approx(-b * math.expm1(-a * dt) / a, rel=1e-13)
    assert chain.Sigma_d[0, 0] == approx(s ** 2 * ou_integral(a, dt), rel=1e-13)
    # Scalar chain: M_d = B_d^2 / Sigma_d; the zoh metric per step is dt b^2 / s^2.
    model = Model.create(A=[[-a]], B=[[b]], Sigma=[[s ** 2]], horizon=dt * steps, w=[1.0],
                         sample_time=dt)
    result = Solver(model).min_energy(p1=0.75, p0=0.4)
    gap2 = float(ndtri(0.75) - ndtri(0.4)) ** 2
    v = s ** 2 * ou_integral(a, dt * steps)
    g2 = sum(math.exp(-2.0 * a * dt * j) for j in range(steps))
    b_d, sigma_d = chain.B_d[0, 0], chain.Sigma_d[0, 0]
    w_zoh = g2 * b_d ** 2 / (dt * b ** 2 / s ** 2)
    w_discrete = g2 * sigma_d
    assert result.e_min_zoh == approx(gap2 * v / (2.0 * w_zoh), rel=1e-11)
    assert result.e_min_discrete == approx(gap2 * v / (2.0 * w_discrete), rel=1e-11)


# -- Lyapunov ------------------------------------------------------------------------------

@pytest.mark.parametrize('seed', range(8))
@pytest.mark.parametrize('n', [1, 3, 6])
def test_continuous_gramian_against_lyapunov_solution(seed, n):
    rng = np.random.default_rng(seed)
    G = rng.normal(size=(n, n))
    A = G - (float(np.linalg.eigvals(G).real.max()) + rng.uniform(0.2, 2.0)) * np.eye(n)
    L = rng.normal(size=(n, n))
    Q = L @ L.T + 0.1 * np.eye(n)
    T = rng.uniform(0.1, 5.0)
    # Infinite-horizon X solves A X + X A^T + Q = 0; then G(T) = X - e^{AT} X e^{A^T T}.
    X = scipy.linalg.solve_continuous_lyapunov(A, -Q)
    E = scipy.linalg.expm(A * T)
    expected = X - E @ X @ E.T
    transition, (gram,) = gramians.gramians(A, [Q], T)
    np.testing.assert_allclose(gram, expected, rtol=1e-9, atol=1e-11 * np.abs(expected).max())
    np.testing.assert_allclose(transition, E, rtol=1e-10, atol=1e-13)
    np.testing.assert_allclose(gramians.gramian(A, Q, T), gram, rtol=0, atol=0)


@pytest.mark.parametrize('seed', range(6))
@pytest.mark.parametrize('abscissa', [-0.5, 0.0, 0.8, 2.0])
def test_gramian_satisfies_finite_horizon_lyapunov_identity(seed, abscissa):
    # For any A (also unstable): A G + G A^T + Q = e^{AT} Q e^{A^T T}, since both sides
    # integrate d/ds (e^{As} Q e^{A^T s}) over [0, T].
    rng = np.random.default_rng(100 + seed)
    n = 4
    G0 = rng.normal(size=(n, n))
    A = G0 + (abscissa - float(np.linalg.eigvals(G0).real.max())) * np.eye(n)
    L = rng.normal(size=(n, 2))
    Q = L @ L.T
    T = 2.5
    transition, (gram,) = gramians.gramians(A, [Q], T)
    E = scipy.linalg.expm(A * T)
    residual = A @ gram + gram @ A.T + Q - E @ Q @ E.T
    scale = np.linalg.norm(A) * np.linalg.norm(gram) + np.linalg.norm(E @ Q @ E.T)
    assert np.linalg.norm(residual) <= 1e-12 * scale
    np.testing.assert_allclose(transition, E, rtol=1e-11, atol=1e-12 * np.abs(E).max())
    assert np.linalg.eigvalsh(gram)[0] >= -1e-12 * np.linalg.norm(gram)


def test_stiff_gramian_stays_finite_and_accurate():
    # e^{-A T} would overflow for this A; the Gramian itself is just Q / (2 lambda).
    lam, T = 400.0, 10.0
    A = np.diag([-lam, -1.0])
    Q = np.diag([2.0, 0.5])
    gram = gramians.gramian(A, Q, T)
    expected = np.diag([2.0 * -math.expm1(-2 * lam * T) / (2 * lam),
                        0.5 * -math.expm1(-2 * T) / 2.0])
    np.testing.assert_allclose(gram, expected, rtol=1e-11, atol=1e-300)


# -- zero-order hold of the double integrator ------------------------------------------

@pytest.mark.parametrize('dt', [1e-4, 0.01, 0.2, 1.0, 3.0])
def test_zoh_discretization_of_double_integrator(dt):
    Sigma = np.array([[0.3, 0.1], [0.1, 0.5]])
    a, b, c = Sigma[0, 0], Sigma[0, 1], Sigma[1, 1]
    chain = discretize.discretize_zoh(np.array(DOUBLE_INTEGRATOR['A']),
                                      np.array(DOUBLE_INTEGRATOR['B']), Sigma, dt)
    np.testing.assert_allclose(chain.A_d, [[1.0, dt], [0.0, 1.0]], rtol=1e-14, atol=1e-16)
    np.testing.assert_allclose(chain.B_d[:, 0], [dt ** 2 / 2, dt], rtol=1e-13, atol=0)
    expected = np.array([[a * dt + b * dt ** 2 + c * dt ** 3 / 3, b * dt + c * dt ** 2 / 2],
                         [b * dt + c * dt ** 2 / 2, c * dt]])
    np.testing.assert_allclose(chain.Sigma_d, expected, rtol=1e-12, atol=0)
    assert chain.sample_time == dt


@pytest.mark.parametrize('dt', [0.05, 0.25, 1.0])
def test_drone_chain_metric_equals_dt_m(dt):
    # Sigma_d e2 = sigma^2 B_d for Sigma = sigma^2 I, so M_d = B_d^T Sigma_d^-1 B_d = dt / sigma^2.
    sigma = 0.5
    chain = discretize.discretize_zoh(np.array(DOUBLE_INTEGRATOR['A']),
                                      np.array(DOUBLE_INTEGRATOR['B']),
                                      sigma ** 2 * np.eye(2), dt)
    M_d = chain.B_d.T @ np.linalg.solve(chain.Sigma_d, chain.B_d)
    assert M_d[0, 0] == approx(dt / sigma ** 2, rel=1e-12)
    solver = Solver(drone(sigma, 1.0, sample_time=dt))
    sampled = solver.cache.sampled(1.0, dt)
    assert sampled.chain_effort.weight[0, 0] == approx(dt / sigma ** 2, rel=1e-12)
