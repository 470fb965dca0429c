"""
Rank from B, factored Gramians and error estimates, against 50-digit references.

Each test is a defect of the earlier dense, lambda_max-based engine: an
ill-conditioned Sigma deleting the cheapest input, nearly dependent input
columns, refusals of well-posed directions (Jordan block, integrator chain,
nearly unreachable w), sampled metrics of a stiff fast mode printed as 0, an
oscillator sampled at its period printed as if exact, an overflow named an
underflow, and a plan limit ignored offline.  The perturbation test checks
every reported ``rel_error_estimate`` against the error measured on 50 plants.
"""

import math
import warnings

from mpmath import mp
import numpy as np
import pytest
from qeelgs_ros.engine import Model, ModelError, NumericalLimitError, Solver
import qeelgs_ros.engine.solver as solver_module
from qeelgs_ros.engine.solver import ACCURACY_RTOL
from qeelgs_ros.engine.terminal import _cut_bound
import support.reference as mpr
from support.schedule_plants import schedule_of, segment


def reference_for(model, steps=None):
    """Return the 50-digit reference of a model (with its sampled quantities for a dt)."""
    reference = mpr.Reference(model.A, model.B, model.Sigma, model.horizon, model.w,
                              threshold=model.threshold, x0=model.x0, P0=model.P0, R=model.R)
    if model.sample_time is not None:
        reference = reference.with_sample_time(model.sample_time, steps or model.steps)
    return reference


def rel(value, exact):
    """Relative error of an engine float against an mpmath number."""
    return float(mpr.relative_error(value, exact))


def spd(rng, n, condition=10.0):
    """Return a random SPD matrix with eigenvalues from 1 down to 1 / condition."""
    q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    matrix = q @ np.diag(np.logspace(0, -math.log10(condition), n)) @ q.T
    return 0.5 * (matrix + matrix.T)


# -- rank from B, never from the noise --------------------------------------------------------

@pytest.mark.parametrize('condition', [1e12, 1e13, 1e15])
def test_identity_input_with_ill_conditioned_noise_has_r2_one(condition):
    # B = I: B M^+ B^T = Sigma exactly, so R_T^2 = 1 for every w however Sigma is conditioned.
    for n, w in ((2, [1.0, 0.0]), (2, [0.0, 1.0]), (2, [0.3, -0.7]), (6, np.arange(1.0, 7.0))):
        rng = np.random.default_rng(n)
        Sigma = np.diag(np.logspace(0, -math.log10(condition), n)) if n == 2 else spd(
            rng, n, condition)
        model = Model.create(rng.normal(size=(n, n)) - 2 * np.eye(n), np.eye(n), Sigma, 1.0, w)
        solver = Solver(model)
        snr = solver.snr()
        assert abs(snr.r2 - 1.0) <= 1e-12 and snr.reachable
        assert snr.rel_error_estimate <= ACCURACY_RTOL
        result = solver.min_energy(p1=0.9, p0=0.5)
        exact = mpr.energy_of_gap(mpr.ppf(0.9), 1.0)
        assert abs(result.e_min / exact - 1.0) <= 1e-12


def test_nearly_dependent_input_columns_keep_their_rank():
    # W_c depends on range(B) only: columns 1e-7 apart span a plane, not a line.
    rng = np.random.default_rng(5)
    n = 4
    b = rng.normal(size=n)
    B = np.column_stack([b, b + 1e-7 * np.eye(n)[3]])
    model = Model.create(rng.normal(size=(n, n)) - 1.5 * np.eye(n), B, spd(rng, n), 1.3,
                         rng.normal(size=n))
    reference = reference_for(model)
    assert reference.rank == 2
    snr = Solver(model).snr()
    error = rel(snr.r2, reference.r2)
    assert error <= snr.rel_error_estimate <= ACCURACY_RTOL
    assert error <= 1e-7
    with mp.workdps(mpr.DPS):
        one_column = mpr.Reference(model.A, B[:, :1], model.Sigma, model.horizon, model.w)
        assert abs(one_column.r2 / reference.r2 - 1) > 0.01  # the cut would be visible


# -- well-posed directions that were refused --------------------------------------------------

def test_jordan_block_input_end_is_answered():
    # Upper Jordan block (eigenvalue -0.1): e8 is the input end of the chain, its forms are
    # tiny against lambda_max of the Gramians, and the answer is perfectly conditioned.
    n = 8
    rng = np.random.default_rng(8)
    A = -0.1 * np.eye(n) + np.diag(np.ones(n - 1), 1)
    model = Model.create(A, rng.normal(size=(n, 2)), spd(rng, n), 200.0, np.eye(n)[7])
    reference = reference_for(model)
    result = Solver(model).min_energy(p1=0.9, p0=0.5)
    assert result.feasible
    for name, exact in (('r2', reference.r2), ('w_v_w', reference.v),
                        ('e_min', reference.min_energy(p1=0.9, p0=0.5)['e_min'])):
        error = rel(getattr(result, name), exact)
        assert error <= 1e-10, name
    assert rel(result.r2, reference.r2) <= result.rel_error_estimate


def test_integrator_chain_input_end_is_answered():
    # Eight integrators, B = Sigma = I, T = 50: for w = e8 exactly V = W = 50, R_T^2 = 1.
    n = 8
    A = np.diag(np.ones(n - 1), 1)
    model = Model.create(A, np.eye(n), np.eye(n), 50.0, np.eye(n)[7])
    result = Solver(model).min_energy(p1=0.9, p0=0.5)
    assert abs(result.w_v_w / 50.0 - 1) <= 1e-10 and abs(result.w_wc_w / 50.0 - 1) <= 1e-10
    assert abs(result.r2 - 1.0) <= 1e-10
    assert result.rel_error_estimate <= 1e-10


def test_nearly_unreachable_direction_is_answered():
    # Input on the first of three decoupled modes; w^T W_c w / lambda_max(W_c) = 3e-11.
    c2 = 3e-11
    A = np.diag([-1.0, -2.0, -0.5])
    model = Model.create(A, [[1.0], [0.0], [0.0]], np.diag([2.0, 1.0, 3.0]), 1.5,
                         [math.sqrt(c2), math.sqrt(1.0 - c2), 0.0])
    reference = reference_for(model)
    result = Solver(model).min_energy(p1=0.9, p0=0.5)
    assert result.feasible
    error = rel(result.e_min, reference.min_energy(p1=0.9, p0=0.5)['e_min'])
    assert error <= 1e-8 and error <= result.rel_error_estimate <= ACCURACY_RTOL


# -- sampled figures -----------------------------------------------------------------------

def test_stiff_fast_mode_sampled_metrics_are_answered():
    # Rates from -1e6 to -1e-3, dt = 0.01, w on the fastest mode: only the last step reaches
    # it, its sampled forms are tiny against the Gramians' norms, and both are conditioned.
    A = np.diag([-1e6, -1e2, -1.0, -1e-3])
    rng = np.random.default_rng(11)
    model = Model.create(A, rng.normal(size=(4, 2)), spd(rng, 4), 1.0, np.eye(4)[0],
                         sample_time=0.01)
    reference = reference_for(model)
    expected = reference.min_energy(p1=0.9, p0=0.5)
    result = Solver(model).min_energy(p1=0.9, p0=0.5)
    assert result.sampled_reason == ''
    for name in ('e_min', 'e_min_zoh', 'e_min_discrete'):
        value = getattr(result, name)
        assert value is not None and math.isfinite(value), name
        assert rel(value, expected[name]) <= 1e-8, name
    for name in ('zoh', 'discrete'):
        error = rel(getattr(result, f'e_min_{name}'), expected[f'e_min_{name}'])
        assert error <= getattr(result, f'rel_error_estimate_{name}')


def test_oscillator_sampled_at_its_period_is_refused_with_its_estimate():
    # e^{A dt} = I and B_d ~ 0 to rounding: the sampled metrics are not resolved.
    omega = 2.0 * math.pi
    A = [[0.0, omega], [-omega, 0.0]]
    model = Model.create(A, [[0.0], [1.0]], np.eye(2), 10.0, [1.0, 0.0], sample_time=1.0)
    solver = Solver(model)
    result = solver.min_energy(p1=0.9, p0=0.5)
    assert result.feasible and math.isfinite(result.e_min)
    assert result.e_min_zoh is None and result.e_min_discrete is None
    assert 'estimated relative error' in result.sampled_reason
    snr = solver.snr()
    assert snr.r2_zoh is None and snr.r2_discrete is None and snr.sampled_reason
    for mode in ('zoh', 'discrete'):
        with pytest.raises(NumericalLimitError) as caught:
            solver.plan(p1=0.9, p0=0.5, mode=mode)
        assert caught.value.rel_error_estimate > ACCURACY_RTOL
        assert 'estimated relative error' in str(caught.value)


def test_huge_noise_is_answered_or_named_an_overflow():
    # Sigma = 1e308 I: the factors (1e154) are representable, the answer R_T^2 = 1 too; where
    # the Gramians themselves leave the range, the refusal says overflow, not underflow.
    model = Model.create([[-1.0, 0.5], [0.0, -2.0]], np.eye(2), 1e308 * np.eye(2), 1.0,
                         [1.0, 0.5])
    with warnings.catch_warnings():
        warnings.simplefilter('error', RuntimeWarning)
        result = Solver(model).min_energy(p1=0.9, p0=0.5)
    assert abs(result.r2 - 1.0) <= 1e-12
    assert abs(result.e_min / mpr.energy_of_gap(mpr.ppf(0.9), 1.0) - 1.0) <= 1e-12
    growing = Model.create(np.zeros((2, 2)), np.eye(2), 1e308 * np.eye(2), 5.0, [1.0, 0.5])
    with pytest.raises(NumericalLimitError) as caught:
        Solver(growing).min_energy(p1=0.9, p0=0.5)
    assert 'overflow' in str(caught.value) and 'underflow' not in str(caught.value)


# -- plan limits ------------------------------------------------------------------------------

def drone(sample_time=0.1):
    """Return the double integrator with Sigma = 0.25 I."""
    return Model.create([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0]], 0.25 * np.eye(2), 1.0,
                        [1.0, 0.0], sample_time=sample_time)


def test_plan_step_limit_is_the_solvers():
    solver = Solver(drone(), max_plan_steps=5)
    with pytest.raises(ModelError) as caught:
        solver.plan(p1=0.9)
    assert 'max_plan_steps = 5' in str(caught.value) and '10 steps' in str(caught.value)
    assert solver.plan(p1=0.9, sample_time=0.2).steps == 5
    assert solver.with_model(drone()).max_plan_steps == 5
    assert solver.with_max_plan_steps(10).plan(p1=0.9).steps == 10
    for bad in (-5, 0, 1e30, 'lots', True, 2.5):
        with pytest.raises(ModelError) as caught:
            Solver(drone(), max_plan_steps=bad)
        assert caught.value.field == 'max_plan_steps'


def test_plan_output_limit(monkeypatch):
    monkeypatch.setattr(solver_module, 'MAX_PLAN_VALUES', 7)
    with pytest.raises(ModelError) as caught:
        Solver(drone()).plan(p1=0.9)
    assert 'more than the limit of 7' in str(caught.value)


def ill_conditioned_weight(condition):
    """Return a plant whose effort weight R is dense with the given condition number."""
    rng = np.random.default_rng(3)
    q, _ = np.linalg.qr(rng.normal(size=(2, 2)))
    R = q @ np.diag([1.0, 1.0 / condition]) @ q.T
    return Model.create([[-0.5, 1.0], [0.0, -1.0]], rng.normal(size=(2, 2)), np.eye(2), 1.0,
                        [1.0, 0.3], R=0.5 * (R + R.T), sample_time=0.1)


def test_plan_energy_with_an_ill_conditioned_weight_is_its_rows_energy():
    # The energy of the rows is summed with error-free products: exact to rounding however
    # R is conditioned (a plain u^T R u loses eps cond(R)).
    model = ill_conditioned_weight(1e8)
    plan = Solver(model).plan(p1=0.9, p0=0.5)
    reference = reference_for(model)
    energy, _ = reference.zoh_energy_and_shift(plan.u, 'zoh')
    assert rel(plan.energy, energy) <= 1e-13
    exact = reference.min_energy(p1=0.9, p0=0.5)['e_min_zoh']
    assert rel(plan.e_min, exact) <= plan.rel_error_estimate <= ACCURACY_RTOL
    assert rel(energy, exact) <= 1e-12  # the rows are optimal to second order


def test_weight_of_condition_1e12_is_refused_with_its_estimate():
    # R^-1 is known to eps cond(R) = 2e-4 only: the energies are refused, not printed.
    solver = Solver(ill_conditioned_weight(1e12))
    for call in (lambda: solver.min_energy(p1=0.9, p0=0.5), solver.snr,
                 lambda: solver.plan(p1=0.9, p0=0.5)):
        with pytest.raises(NumericalLimitError) as caught:
            call()
        assert caught.value.rel_error_estimate > ACCURACY_RTOL


# -- the error estimates ------------------------------------------------------------------

def perturbation_plants():
    """50 plants: random ones and the hard families (stiff, unstable, Jordan, ill-conditioned)."""
    plants = []
    rng = np.random.default_rng(2024)
    for index in range(50):
        n = 2 + index % 3
        family = index % 5
        A = rng.normal(size=(n, n))
        if family == 0:  # random, stable
            A -= (float(np.linalg.eigvals(A).real.max()) + 0.5) * np.eye(n)
            horizon = 1.5
        elif family == 1:  # stiff, mixed basis
            S = np.eye(n) + 0.3 * rng.normal(size=(n, n))
            A = S @ np.diag(-np.logspace(0, 4, n)) @ np.linalg.inv(S)
            horizon = 1.0
        elif family == 2:  # unstable
            A += (1.0 - float(np.linalg.eigvals(A).real.max())) * np.eye(n)
            horizon = 5.0
        elif family == 3:  # Jordan block
            A = -0.3 * np.eye(n) + np.diag(np.ones(n - 1), 1)
            horizon = 20.0
        else:  # ill-conditioned noise, nearly dependent inputs
            A -= (float(np.linalg.eigvals(A).real.max()) + 0.5) * np.eye(n)
            horizon = 2.0
        B = rng.normal(size=(n, 2))
        Sigma = spd(rng, n, 1e10 if family == 4 else 10.0)
        if family == 4:
            B[:, 1] = B[:, 0] + 1e-6 * rng.normal(size=n)
        plants.append((family, Model.create(A, B, Sigma, horizon, rng.normal(size=n))))
    return plants


#: Largest estimate / error where the error is measurable (above 1e-13), in every family.
RATIO_LIMIT = 100.0


def test_error_estimates_cover_the_measured_errors():
    measured = 0
    for family, model in perturbation_plants():
        reference = reference_for(model)
        solver = Solver(model)
        try:
            snr = solver.snr()
            result = solver.min_energy(p1=0.9, p0=0.3)
        except NumericalLimitError as error:
            assert error.rel_error_estimate > ACCURACY_RTOL
            continue
        for value, exact, estimate in (
                (snr.r2, reference.r2, snr.rel_error_estimate),
                (result.e_min, reference.min_energy(p1=0.9, p0=0.3)['e_min'],
                 result.rel_error_estimate)):
            error = rel(value, exact)
            assert error <= estimate, (family, error, estimate)
            if error > 1e-13:
                measured += 1
                assert estimate <= RATIO_LIMIT * error, (family, error, estimate)
    assert measured >= 10  # the hard families do have measurable errors


def dependent_inputs_plants(count, seed=7):
    """Yield random plants with two input columns 1e-8 to 1e-4 apart and Sigma up to 1e11."""
    rng = np.random.default_rng(seed)
    for _ in range(count):
        n = int(rng.integers(3, 6))
        A = rng.normal(size=(n, n))
        A -= (float(np.linalg.eigvals(A).real.max()) + 0.5) * np.eye(n)
        B = rng.normal(size=(n, int(rng.integers(2, 4))))
        B[:, 1] = B[:, 0] + 10 ** rng.uniform(-8, -4) * rng.normal(size=n)
        Sigma = spd(rng, n, 10 ** rng.uniform(1, 11))
        yield Model.create(A, B, Sigma, float(rng.uniform(0.5, 3.0)), rng.normal(size=n))


def test_error_estimates_cover_ill_conditioned_noise_with_dependent_inputs():
    # On these plants the row bounds of the effort factor fall short of the error (up to 7x):
    # the Sigma-weighted projection onto a nearly dependent range(B) moves with Sigma's
    # rounding.  The estimate measured from the perturbed inputs covers it.
    plants = list(dependent_inputs_plants(160))
    for index in (63, 70, 78, 159):
        model = plants[index]
        snr = Solver(model).snr()
        error = rel(snr.r2, reference_for(model).r2)
        assert 1e-10 < error <= snr.rel_error_estimate <= ACCURACY_RTOL, (index, error)


def test_the_noise_cut_of_a_schedule_bounds_every_segment():
    # A later segment whose Sigma has a rounding-level eigenvalue (cut by the rank
    # decision) and a growing drift: the first segment's plant alone has no cut at all.
    c, s = math.cos(0.5), math.sin(0.5)
    strong, weak = np.array([c, s]), np.array([-s, c])
    rounding = 0.3 * np.outer(strong, strong) + 1e-17 * np.outer(weak, weak)
    rounding = 0.5 * (rounding + rounding.T)
    B = strong[:, None]
    segments = [segment('calm', 0.5, A=-np.eye(2), B=B, Sigma=0.3 * np.eye(2)),
                segment('cut', 0.5, A=0.5 * np.eye(2), B=B, Sigma=rounding)]
    model = Model.from_schedule(schedule_of(segments), w=[1.0, 0.0])
    first = Model.create(A=-np.eye(2), B=B, Sigma=0.3 * np.eye(2), horizon=1.0, w=[1.0, 0.0])
    second = Model.create(A=0.5 * np.eye(2), B=B, Sigma=rounding, horizon=1.0, w=[1.0, 0.0])
    assert _cut_bound(first, 1.0) == 0.0
    assert _cut_bound(model, 1.0) >= _cut_bound(second, 1.0) > 0.0
