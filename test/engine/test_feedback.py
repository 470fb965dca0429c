"""
The closed-loop optimum: closed forms, the HJB solver, bounds, trade-off, input checks.

Independent references: the binary divergence and the h-transform multiplier at 50
digits (``support.reference``), the energy of the h-transform policy by direct
quadrature (scipy, not the identity E = kappa kl), and an independent sampled dynamic
program (dense Gaussian transition, cubic splines, candidate controls) extrapolated in
dt.  The plants and :func:`answer` here are shared by the other ``test_feedback_*``
modules.
"""

import math

from hypothesis import given, HealthCheck, settings, strategies as st
import numpy as np
import pytest
from qeelgs_ros.engine import feedback_hjb, feedback_tradeoff
from qeelgs_ros.engine import Model, ModelError, Solver
from qeelgs_ros.engine.equality import Probability, resolve
from qeelgs_ros.engine.feedback import closed_loop
from qeelgs_ros.engine.feedback_reduction import binary_kl, kappa_profile, kappa_range
from qeelgs_ros.engine.feedback_tradeoff import kl_array, tradeoff
import scipy.integrate
import scipy.interpolate
import scipy.linalg
from scipy.stats import norm
import support.reference as mpr

#: The drone example (ERRATA item 1): open loop from 0.7 to 0.9.
DRONE_OPEN = 1.1465554336


def drone(p0=0.7, **extra):
    """Return the paper's double integrator with the threshold placed so the baseline is p0."""
    threshold = -norm.ppf(p0) * math.sqrt(1.0 / 3.0)
    return Model.create(A=[[0, 1], [0, 0]], B=[[0], [1]], Sigma=[[0.25, 0], [0, 0.25]],
                        horizon=1.0, w=[1, 0], threshold=threshold, **extra)


def kappa_constant(R_scale=None, **extra):
    """B = I: kappa = 1 (M = Sigma^-1), or kappa = R_scale with R = R_scale Sigma^-1."""
    Sigma = np.array([[0.5, 0.1], [0.1, 0.3]])
    R = None if R_scale is None else R_scale * np.linalg.inv(Sigma)
    return Model.create(A=[[-0.5, 1.0], [0.0, -1.0]], B=np.eye(2), Sigma=Sigma, R=R,
                        horizon=1.0, w=[1.0, 0.5], threshold=0.2, **extra)


def kappa_varying(**extra):
    """Two modes, one input: kappa(t) runs from 1 at T to 2 at t -> -infinity."""
    return Model.create(A=[[0, 0], [0, -2]], B=[[1], [1]], Sigma=np.eye(2), horizon=1.0,
                        w=[1, 1], threshold=0.3, **extra)


def planar(**extra):
    """Return a damped planar base: 4 states, 2 inputs, noise mostly on the velocities."""
    A = np.array([[0, 1, 0, 0], [0, -0.4, 0, 0], [0, 0, 0, 1], [0, 0, 0, -0.8]], dtype=float)
    B = np.array([[0, 0], [1, 0.2], [0, 0], [0.1, 1]], dtype=float)
    Sigma = np.diag([0.02, 0.2, 0.03, 0.3])
    return Model.create(A=A, B=B, Sigma=Sigma, horizon=1.5, w=[1, 0.3, 0.5, 0.1],
                        threshold=0.1, x0=[0.05, 0, -0.1, 0], **extra)


def baseline(solver):
    """Return the model's own baseline p0 as a :class:`Probability` (from the quantile)."""
    result = solver.min_energy(p1=0.5)
    z0 = norm.ppf(result.p0) if result.p0 <= 0.5 else -norm.ppf(result.q0)
    return Probability.from_z(z0)


def answer(model, p1=None, q1=None, p0=None, q0=None, sample_time=None, mode='zoh',
           metrics=('zoh',), **options):
    """Run :func:`closed_loop` the way ``Solver.feedback`` would."""
    solver = Solver(model).warm()
    cache = solver.cache
    base = resolve('p0', p0, q0) or baseline(solver)
    target = resolve('p1', p1, q1)
    sampled = None if sample_time is None else cache.sampled(model.horizon, sample_time)
    return closed_loop(model, cache.effort, cache.horizon(model.horizon), target, base,
                       sampled=sampled, mode=mode, metrics=metrics, **options), solver


def _probability(p=None, q=None):
    return resolve('p', p, q)


# -- the binary divergence and the h-transform, against 50 digits -----------------------------

KL_CASES = [{'p1': 0.9, 'p0': 0.7}, {'p1': 0.2, 'p0': 0.7}, {'q1': 1e-6, 'p0': 0.7},
            {'q1': 1e-12, 'q0': 1e-3}, {'p1': 1e-9, 'p0': 0.5}, {'p1': 0.5 + 1e-9, 'p0': 0.5},
            {'q1': 0.3 - 1e-12, 'q0': 0.3}]


@pytest.mark.parametrize('case', KL_CASES)
def test_binary_kl_matches_50_digits(case):
    target = _probability(case.get('p1'), case.get('q1'))
    base = _probability(case.get('p0'), case.get('q0'))
    expected = mpr.binary_kl(**case)
    assert binary_kl(target, base) == pytest.approx(float(expected), rel=1e-12, abs=0)


@pytest.mark.parametrize('case', [{'p1': 0.9, 'p0': 0.7}, {'q1': 1e-6, 'p0': 0.7},
                                  {'p1': 0.2, 'p0': 0.7}])
@pytest.mark.parametrize('z', [-30.0, -3.0, -0.1, 0.0, 0.7, 5.0, 30.0])
@pytest.mark.parametrize('remaining', [1e-6, 0.3, 1.0])
def test_h_transform_multiplier_matches_50_digits(case, z, remaining):
    target = _probability(case.get('p1'), case.get('q1'))
    base = _probability(case.get('p0'), case.get('q0'))
    engine = float(feedback_hjb.h_transform_multiplier(1.7, target, base, remaining, z))
    expected = float(mpr.h_transform_multiplier(1.7, target.p, target.q, base.p, base.q,
                                                remaining, z))
    assert engine == pytest.approx(expected, rel=1e-11, abs=1e-300)


def h_transform_energy(kappa, target, base):
    """
    Energy of the h-transform policy by direct quadrature (not from E = kappa kl).

    ``E = kappa c^2 int_0^1 dv / v int phi(x) F((z0 + sqrt(1 - v^2) x) / v) dx`` with
    ``F(zeta) = phi(zeta)^2 / h(zeta)``, ``c = p1/p0 - q1/q0`` (``u = v^2`` the
    remaining normalized variance, ``z = z0 + sqrt(1 - u) x`` the statistic).
    """
    z0 = base.z
    slope = target.p / base.p - target.q / base.q

    def tilted(zeta):
        return norm.pdf(zeta) ** 2 / (target.p / base.p * norm.cdf(zeta)
                                      + target.q / base.q * norm.cdf(-zeta))

    def inner(v):
        if v == 0.0:
            return norm.pdf(z0) * scipy.integrate.quad(tilted, -np.inf, np.inf,
                                                       epsabs=0, epsrel=1e-13, limit=200)[0]
        sd = math.sqrt(1.0 - v * v)
        centre = -z0 / sd

        def integrand(x):
            return norm.pdf(x) * tilted((z0 + sd * x) / v)
        parts = [scipy.integrate.quad(integrand, low, high, epsabs=0, epsrel=1e-13,
                                      limit=200)[0]
                 for low, high in ((-np.inf, centre), (centre, np.inf))]
        return sum(parts) / v

    value = scipy.integrate.quad(inner, 0.0, 1.0, epsabs=0, epsrel=1e-12, limit=200)[0]
    return kappa * slope * slope * value


@pytest.mark.parametrize('p1', [0.9, 0.2])
def test_constant_kappa_closed_form_matches_quadrature(p1):
    closed, _ = answer(kappa_constant(R_scale=2.5), p1=p1, p0=0.7)
    result = closed.result
    assert result.method == 'closed_form' and result.kappa_constant
    assert result.kappa_min == pytest.approx(2.5, rel=1e-9)
    expected = h_transform_energy(2.5, _probability(p1), _probability(0.7))
    assert result.e_min_feedback == pytest.approx(expected, rel=1e-9)
    assert result.kl_floor == pytest.approx(2.5 * float(mpr.binary_kl(p1=p1, p0=0.7)),
                                            rel=1e-12)


def test_kappa_is_one_when_the_noise_enters_through_the_inputs():
    closed, _ = answer(kappa_constant(), q1=1e-6, p0=0.7)
    result = closed.result
    assert result.kappa_min == pytest.approx(1.0, rel=1e-12)
    assert result.kappa_max == pytest.approx(1.0, rel=1e-12)
    assert result.e_min_feedback == pytest.approx(
        float(mpr.binary_kl(q1=1e-6, p0=0.7)), rel=1e-12)
    assert result.e_min_feedback < result.e_min


# -- the HJB solver ---------------------------------------------------------------------------


def _hjb(model, target, base):
    solver = Solver(model).warm()
    prof = feedback_hjb.profile(model.A, model.Sigma, solver.cache.effort.gram_weight,
                                model.w, model.horizon)
    if target.p >= base.p:
        return feedback_hjb.continuous_optimum(prof, base.z, 0.0, target.q, target.p, 1.0)
    return feedback_hjb.continuous_optimum(prof, -base.z, 0.0, target.p, target.q, 1.0)


@pytest.mark.parametrize('case', [{'p1': 0.9, 'p0': 0.7}, {'q1': 1e-6, 'p0': 0.7},
                                  {'p1': 0.05, 'p0': 0.6}, {'p1': 0.7, 'q0': 1e-3}])
@pytest.mark.parametrize('R_scale', [None, 2.5])
def test_hjb_matches_the_closed_form_on_constant_kappa(case, R_scale):
    target = _probability(case.get('p1'), case.get('q1'))
    base = _probability(case.get('p0'), case.get('q0'))
    solution = _hjb(kappa_constant(R_scale=R_scale), target, base)
    kappa = 1.0 if R_scale is None else R_scale
    assert solution.energy == pytest.approx(kappa * binary_kl(target, base), rel=1e-6)


def _independent_slices(model, steps):
    """Per-step integrals of sigma^2 and b by Gauss-Legendre on expm (not the engine's)."""
    A, B, Sigma, w, T = model.A, model.B, model.Sigma, model.w, model.horizon
    M = B.T @ np.linalg.solve(Sigma, B)
    Q = B @ np.linalg.pinv(M) @ B.T
    nodes, weights = np.polynomial.legendre.leggauss(12)
    edges = np.linspace(0.0, T, steps + 1)
    noise, gain = np.empty(steps), np.empty(steps)
    for k in range(steps):
        half = 0.5 * (edges[k + 1] - edges[k])
        times = half * nodes + 0.5 * (edges[k] + edges[k + 1])
        costates = [scipy.linalg.expm(A.T * (T - t)) @ w for t in times]
        noise[k] = half * sum(c @ Sigma @ c * x for c, x in zip(costates, weights))
        gain[k] = half * sum(c @ Q @ c * x for c, x in zip(costates, weights))
    return noise / noise.sum(), gain / noise.sum()


def independent_dual(model, steps, lam, start, target_miss, step=0.02, candidates=801):
    """
    Dual value ``V(lambda) - lambda q1`` of the sampled problem with feedback every T/steps.

    The input within a step has the cheapest shape (cost ``r^2 / (2 int b)``); dense
    Gaussian transition (trapezoid), cubic splines, a fan of candidate shifts r refined
    by a parabola.  As the steps shrink it tends to the continuous dual value.
    """
    noise, gain = _independent_slices(model, steps)
    z = start + step * np.arange(math.floor((-8.0 - start) / step), math.ceil(9.0 / step) + 1)
    expected = lam * norm.cdf(-z / math.sqrt(noise[-1]))
    offsets = np.arange(-(z.size - 1), z.size) * step
    rows = np.arange(z.size)
    for k in range(steps - 1, -1, -1):
        spline = scipy.interpolate.CubicSpline(z, expected)
        reach = 1.05 * math.sqrt(2.0 * gain[k] * lam) + 2 * step
        shifts = np.linspace(-reach, reach, candidates)
        total = shifts ** 2 / (2 * gain[k]) + spline(np.clip(z[:, None] + shifts, z[0], z[-1]))
        best = np.clip(np.argmin(total, axis=1), 1, candidates - 2)
        low, mid, high = total[rows, best - 1], total[rows, best], total[rows, best + 1]
        curvature = low - 2 * mid + high
        value = np.where(curvature > 0,
                         mid - (low - high) ** 2 / (8 * np.where(curvature > 0, curvature, 1)),
                         mid)
        if k > 0:
            kernel = np.exp(-0.5 * offsets ** 2 / noise[k - 1])
            padded = np.concatenate([np.full(z.size - 1, value[0]), value,
                                     np.full(z.size - 1, value[-1])])
            expected = np.convolve(padded, kernel / kernel.sum(), mode='valid')
    return float(value[np.argmin(np.abs(z - start))]) - lam * target_miss


def test_hjb_matches_an_independent_sampled_dp_extrapolated_in_dt():
    model = drone()
    closed, _ = answer(model, p1=0.9, p0=0.7)
    result = closed.result
    assert result.method == 'hjb' and not result.kappa_constant
    start = norm.ppf(0.7)
    duals = [independent_dual(model, steps, result.lam, start, 0.1) for steps in (50, 100, 200)]
    # First-order in dt (verified by the ratio of the differences), then one more order.
    ratio = (duals[0] - duals[1]) / (duals[1] - duals[2])
    assert 1.8 < ratio < 2.2
    first = [2 * duals[1] - duals[0], 2 * duals[2] - duals[1]]
    extrapolated = (4 * first[1] - first[0]) / 3
    assert result.e_min_feedback == pytest.approx(extrapolated, rel=3e-5)
    assert result.e_min_feedback < duals[2]


def test_hjb_error_estimate_and_second_order_levels():
    solution = _hjb(drone(), _probability(0.9), _probability(0.7))
    levels = solution.levels
    ratio = (levels[0] - levels[1]) / (levels[1] - levels[2])
    assert 3.5 < ratio < 4.5
    assert solution.error < 1e-4 * solution.energy
    assert abs(solution.energy - levels[2]) < abs(levels[2] - levels[1])


def test_drone_feedback_figures():
    closed, _ = answer(drone(), p1=0.9, p0=0.7)
    result = closed.result
    assert result.e_min == pytest.approx(DRONE_OPEN, rel=1e-9)
    assert result.kl_floor == pytest.approx(float(mpr.binary_kl(p1=0.9, p0=0.7)), rel=1e-12)
    assert result.kappa_min == pytest.approx(2.0, rel=1e-9)
    assert result.kappa_max == math.inf
    assert 2.0 * result.kl_floor < result.e_min_feedback < result.e_min
    assert result.feedback_ratio == pytest.approx(result.e_min_feedback / result.e_min)


def test_kappa_profile_of_the_drone():
    model = drone()
    solver = Solver(model)
    times = np.array([0.0, 0.25, 0.5, 0.9, 1.0])
    gain, noise, kappa = kappa_profile(model.A, model.Sigma, solver.cache.effort.gram_weight,
                                       model.w, 1.0, times)
    to_go = 1.0 - times
    np.testing.assert_allclose(gain, to_go ** 2 / 4, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(noise, 0.25 * (1 + to_go ** 2), rtol=1e-12)
    np.testing.assert_allclose(kappa[:-1], (1 + to_go[:-1] ** 2) / to_go[:-1] ** 2, rtol=1e-12)
    assert kappa[-1] == math.inf


# -- bounds on random plants ------------------------------------------------------------------


@st.composite
def plants(draw):
    n = draw(st.integers(2, 4))
    m = draw(st.integers(1, n))
    seed = draw(st.integers(0, 2 ** 31 - 1))
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n)) * draw(st.floats(0.1, 1.5))
    B = rng.standard_normal((n, m))
    L = rng.standard_normal((n, n))
    Sigma = L @ L.T + 0.2 * np.eye(n)
    R = None
    if draw(st.booleans()):
        K = rng.standard_normal((m, m))
        R = K @ K.T + 0.3 * np.eye(m)
    w = rng.standard_normal(n)
    horizon = draw(st.floats(0.3, 2.0))
    return Model.create(A=A, B=B, Sigma=Sigma, R=R, horizon=horizon, w=w)


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(model=plants(), p0=st.floats(0.05, 0.95), p1=st.floats(0.02, 0.98))
def test_feedback_bounds_on_random_plants(model, p0, p1):
    if abs(p1 - p0) < 1e-3:
        return
    result = answer(model, p1=p1, p0=p0)[0].result
    kl = result.kl_divergence
    slack = 1e-6 + 4 * result.e_min_feedback_error / max(result.e_min_feedback, 1e-300)
    assert result.kappa_min * kl <= result.e_min_feedback * (1 + slack)
    assert result.e_min_feedback <= result.e_min * (1 + slack)
    assert result.e_min_feedback <= result.kappa_max * kl * (1 + slack)
    if model.R is None:
        assert result.kappa_min >= 1 - 1e-9
        assert result.kl_floor == kl


# -- the trade-off ----------------------------------------------------------------------------


def test_tradeoff_closed_form_matches_single_queries():
    model = kappa_constant(R_scale=2.5)
    solver = Solver(model).warm()
    base = _probability(0.7)
    targets = np.array([0.05, 0.4, 0.69, 0.71, 0.9, 0.999])
    curve = tradeoff(model, solver.cache.effort, solver.cache.horizon(1.0), base, p1=targets)
    for p1, e_fb, e_open in zip(targets, curve.e_feedback, curve.e_open):
        single = answer(model, p1=p1, p0=0.7)[0].result
        assert e_fb == pytest.approx(single.e_min_feedback, rel=1e-12)
        assert e_open == pytest.approx(single.e_min, rel=1e-9)
    # Certainty costs kappa kl(1 || p0) = -kappa log p0 with feedback: beyond it q1 = 0.
    certain = -2.5 * math.log(0.7)
    budgets = np.array([0.0, 0.01, 0.5, 0.99 * certain, 1.5 * certain])
    reach = tradeoff(model, solver.cache.effort, solver.cache.horizon(1.0), base, energy=budgets)
    assert reach.p1_feedback[0] == pytest.approx(0.7, rel=1e-12)
    for budget, q1 in zip(budgets[1:-1], reach.q1_feedback[1:-1]):
        assert 2.5 * binary_kl(_probability(q=q1), base) == pytest.approx(budget, rel=1e-9)
    assert reach.q1_feedback[-1] < 1e-100 and reach.q1_open[-1] > 1e-3
    assert (reach.p1_feedback >= reach.p1_open - 1e-12).all()


def test_tradeoff_hjb_matches_single_queries():
    model = drone()
    solver = Solver(model).warm()
    base = _probability(0.7)
    targets = np.array([0.3, 0.75, 0.9, 0.99])
    curve = tradeoff(model, solver.cache.effort, solver.cache.horizon(1.0), base, p1=targets)
    singles = [answer(model, p1=p1, p0=0.7)[0].result for p1 in targets]
    for e_fb, single in zip(curve.e_feedback, singles):
        assert e_fb == pytest.approx(single.e_min_feedback, rel=1e-3)
    budgets = np.array([single.e_min_feedback for single in singles[1:]])
    reach = tradeoff(model, solver.cache.effort, solver.cache.horizon(1.0), base, energy=budgets)
    np.testing.assert_allclose(reach.p1_feedback, targets[1:], rtol=1e-3)
    assert (reach.p1_feedback > reach.p1_open).all()


# -- input checks -----------------------------------------------------------------------------


def test_bad_input_names_the_field():
    model = drone()
    solver = Solver(model).warm()
    cache = solver.cache
    args = (model, cache.effort, cache.horizon(1.0), _probability(0.9), _probability(0.7))
    with pytest.raises(ModelError) as error:
        closed_loop(*args, mode='feedback')
    assert error.value.field == 'mode'
    with pytest.raises(ModelError) as error:
        closed_loop(*args, max_command=0.0)
    assert error.value.field == 'max_command'
    with pytest.raises(ModelError) as error:
        tradeoff(model, cache.effort, cache.horizon(1.0), _probability(0.7), p1=[0.9],
                 energy=[1.0])
    assert error.value.field == 'p1'
    with pytest.raises(ModelError) as error:
        tradeoff(model, cache.effort, cache.horizon(1.0), _probability(0.7), p1=[0.9, 1.0])
    assert error.value.field == 'p1'
    with pytest.raises(ModelError) as error:
        tradeoff(model, cache.effort, cache.horizon(1.0), _probability(0.7), energy=[-1.0])
    assert error.value.field == 'energy'


def test_equal_target_and_baseline_cost_nothing():
    result = answer(drone(), p1=0.7, p0=0.7)[0].result
    assert result.e_min_feedback == 0.0 and result.feasible


def test_kappa_range_is_constant_for_square_inputs():
    model = kappa_constant()
    solver = Solver(model)
    kappas = kappa_range(model.A, model.Sigma, solver.cache.effort.gram_weight, model.w, 1.0)
    assert kappas.constant and kappas.kappa_min == pytest.approx(1.0, rel=1e-12)


def test_random_initial_state_on_constant_kappa():
    spread = np.diag([0.04, 0.02])
    model = kappa_constant(P0=spread)
    closed, solver = answer(model, p1=0.9)
    result = closed.result
    assert result.method == 'cole_hopf' and closed.frame.spread > 0
    # The initial law cannot be tilted: the floor holds but is not attained.
    assert result.kl_divergence < result.e_min_feedback < result.e_min
    prof = feedback_hjb.profile(model.A, model.Sigma, solver.cache.effort.gram_weight,
                                model.w, model.horizon)
    graded = feedback_hjb.continuous_optimum(prof, closed.frame.start, closed.frame.spread,
                                             result.q1, result.p1, 1.0)
    assert graded.energy == pytest.approx(result.e_min_feedback, rel=1e-6)


def test_unreachable_direction_is_an_answer():
    model = Model.create(A=np.zeros((2, 2)), B=[[1], [0]], Sigma=np.eye(2), horizon=1.0,
                         w=[0, 1])
    result = answer(model, p1=0.9, p0=0.5)[0].result
    assert not result.feasible and result.e_min_feedback == math.inf
    assert 'not reachable' in result.reason


# -- the fast paths of the trade-off and the memo -----------------------------------------------


def test_vectorized_divergence_matches_the_scalar_one():
    p0 = 0.7
    targets = np.concatenate([np.linspace(0.01, 0.99, 397), [p0 + 1e-9, p0 - 1e-12, 0.6999]])
    base = _probability(p0)
    vector = kl_array(targets, 1.0 - targets, base.p, base.q)
    scalar = [binary_kl(_probability(p), base) for p in targets]
    np.testing.assert_allclose(vector, scalar, rtol=1e-13, atol=0)


def test_memoized_curve_is_extended_and_matches_single_queries():
    model = drone()
    solver = Solver(model).warm()
    cache = solver.cache
    base = _probability(0.7)
    narrow = tradeoff(model, cache.effort, cache.horizon(1.0), base, p1=[0.8, 0.85])
    # A wider request rebuilds the curve over the union; the narrow one reads it again.
    wide = tradeoff(model, cache.effort, cache.horizon(1.0), base, p1=[0.72, 0.95, 0.999])
    again = tradeoff(model, cache.effort, cache.horizon(1.0), base, p1=[0.8, 0.85])
    for p1, e_fb in zip([0.8, 0.85, 0.72, 0.95, 0.999],
                        list(again.e_feedback) + list(wide.e_feedback)):
        single = answer(model, p1=p1, p0=0.7)[0].result
        assert e_fb == pytest.approx(single.e_min_feedback, rel=1e-3)
    np.testing.assert_allclose(again.e_feedback, narrow.e_feedback, rtol=1e-3)


def test_memo_keys_follow_the_plant():
    model = kappa_varying()
    gain = Solver(model).cache.effort.gram_weight
    first = kappa_range(model.A, model.Sigma, gain, model.w, 1.0)
    # Sigma and M^+ scaled together leave kappa; Sigma alone scales it: a new entry each.
    same = kappa_range(model.A, 2.0 * model.Sigma, 2.0 * gain, model.w, 1.0)
    other = kappa_range(model.A, 2.0 * model.Sigma, gain, model.w, 1.0)
    assert same.kappa_min == pytest.approx(first.kappa_min, rel=1e-12)
    assert other.kappa_min == pytest.approx(2.0 * first.kappa_min, rel=1e-9)
    assert other.kappa_max == pytest.approx(2.0 * first.kappa_max, rel=1e-9)


def test_a_curve_extended_over_a_wide_range_keeps_its_accuracy():
    # A tail target first widens the memoized curve to q1 = 1e-6; targets near p0 read
    # from it must still match single queries (the family is denser for a wide range).
    model = drone()
    solver = Solver(model).warm()
    feedback_tradeoff.clear_memo()
    solver.tradeoff(q1=[1e-6], p0=0.7)
    targets = [0.72, 0.8, 0.95, 0.999]
    curve = solver.tradeoff(p1=targets, p0=0.7)
    for p1, e_fb in zip(targets, curve.e_feedback):
        single = solver.feedback(p1=p1, p0=0.7).result
        assert e_fb == pytest.approx(single.e_min_feedback, rel=1e-4)
