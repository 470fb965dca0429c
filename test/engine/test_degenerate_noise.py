"""
A positive semidefinite Sigma: which models are accepted, and every answer about them.

References: 50-digit ``Sigma^+`` (``support.reference.SemidefiniteReference``), closed
forms for the directions the noise never reaches, the simulated chain for a plan, and
the limit ``Sigma + eps I -> Sigma`` of the positive definite engine.
"""

import math

from hypothesis import given, settings, strategies as st
from mpmath import mp
import numpy as np
import pytest
from qeelgs_ros.engine import Model, ModelError, NumericalLimitError, Solver
from qeelgs_ros.engine.control import effort_factor
from qeelgs_ros.engine.noise import noise_factor, range_excess
from qeelgs_ros.engine.results import DeterministicOutcome
from qeelgs_ros.engine.terminal import DETERMINISTIC_MARGIN, DeterministicTerminalError
from qeelgs_ros.validation import prepare
from qeelgs_ros.validation.halfspace import check_halfspace
from qeelgs_ros.validation.kl import check_kl
import support.reference as mpr

#: The mass-spring-damper of docs/modeling.md with force noise only: velocity noise.
MSD = {'A': [[0.0, 1.0], [-4.0, -0.5]], 'B': [[0.0], [0.5]], 'Sigma': [[0.0, 0.0], [0.0, 0.125]],
       'horizon': 2.0, 'w': [1.0, 0.0], 'threshold': 0.2, 'sample_time': 0.01}
#: Rank 2 of 3, not diagonal, exactly singular in binary: Sigma = G G^T, G = [[1, 0], [1, 1],
#: [0, 2]] / 2; B = G k lies in its range.
G3 = np.array([[1.0, 0.0], [1.0, 1.0], [0.0, 2.0]]) / 2.0
PLANT3 = {'A': [[-0.3, 1.0, 0.0], [0.0, -0.2, 1.0], [0.4, 0.0, -0.5]], 'B': G3 @ [[1.0], [0.5]],
          'Sigma': G3 @ G3.T, 'horizon': 1.5, 'w': [1.0, -0.5, 0.25], 'threshold': 0.1,
          'x0': [0.05, 0.0, -0.1], 'sample_time': 0.05}
#: x1 drives x2, the noise acts on x2 only: it never reaches x1.
DECOUPLED = {'A': [[-1.0, 0.0], [1.0, -2.0]], 'B': [[1.0], [0.0]], 'R': [[1.0]],
             'Sigma': [[0.0, 0.0], [0.0, 0.5]], 'horizon': 1.5, 'w': [1.0, 0.0],
             'threshold': 0.2, 'sample_time': 0.05}
REF_TOL = 1e-12


def solver_of(plant, **changes):
    return Solver(Model.create(**{**plant, **changes}))


def reference_of(plant, **changes):
    plant = {**plant, **changes}
    options = {key: plant[key] for key in ('threshold', 'x0', 'P0', 'R', 'sample_time')
               if key in plant}
    return mpr.SemidefiniteReference(plant['A'], plant['B'], plant['Sigma'], plant['horizon'],
                                     plant['w'], **options)


def rel(value, reference):
    return abs(value / float(reference) - 1.0)


# -- which Sigma is accepted ------------------------------------------------------------


def test_velocity_noise_with_force_input_is_accepted_and_m_is_the_pseudo_inverse():
    solver = solver_of(MSD)
    effort = solver.cache.effort
    # M = B^T Sigma^+ B = 0.25 / 0.125 = 1 / q, and B M^+ B^T = Sigma: R_T^2 = 1 exactly.
    assert effort.weight[0, 0] == pytest.approx(2.0, rel=1e-15)
    np.testing.assert_allclose(effort.gram_weight, MSD['Sigma'], atol=1e-16)
    assert solver.snr().r2 == pytest.approx(1.0, rel=1e-13)
    assert noise_factor(np.array(MSD['Sigma'])).root.shape == (2, 1)


def test_position_input_needs_an_explicit_r():
    plant = {**MSD, 'B': [[1.0], [0.0]]}
    with pytest.raises(ModelError) as info:
        Model.create(**plant)
    error = info.value
    assert error.field == 'system.Sigma'
    for words in ('positive semidefinite (rank 1 of 2)', 'range(B) is not inside range(Sigma)',
                  'part 1 ', 'infinite', 'system.R'):
        assert words in error.reason, (words, error.reason)
    # With R the energy is R's: V from Sigma, W from B R^-1 B^T.
    result = solver_of(plant, R=[[2.0]]).min_energy(p1=0.9)
    reference = reference_of(plant, R=[[2.0]]).min_energy(p1=0.9)
    assert result.feasible and rel(result.e_min, reference['e_min']) < REF_TOL


@pytest.mark.parametrize('part', [1e-10, 1e-14])
def test_b_nearly_in_range_is_refused_with_its_part(part):
    with pytest.raises(ModelError) as info:
        Model.create(**{**MSD, 'B': [[part], [0.5]]})
    assert f'B has a part {2 * part:.3g}' in info.value.reason
    outside, tolerance = range_excess(noise_factor(np.array(MSD['Sigma'])),
                                      np.array([[part], [0.5]]))
    assert outside == pytest.approx(2 * part, rel=1e-12) and outside > tolerance
    assert float(mpr.range_defect([[part], [0.5]], MSD['Sigma'])) == pytest.approx(
        2 * part, rel=1e-12)


def test_b_in_range_to_rounding_is_accepted_and_answers_as_in_range():
    nearly = solver_of(MSD, B=[[1e-17], [0.5]]).min_energy(p1=0.9)
    exact = solver_of(MSD).min_energy(p1=0.9)
    assert rel(nearly.e_min, exact.e_min) < 1e-15 and rel(nearly.r2, exact.r2) < 1e-15


def test_sigma_with_an_exact_tiny_eigenvalue_is_positive_definite():
    # diag(1e-17, q / m^2) is exactly positive definite: the position input is the cheap one.
    plant = {**MSD, 'B': [[1.0], [0.0]], 'Sigma': [[1e-17, 0.0], [0.0, 0.125]]}
    solver = solver_of(plant)
    assert solver.cache.effort.weight[0, 0] == pytest.approx(1e17, rel=1e-15)
    reference = mpr.Reference(plant['A'], plant['B'], plant['Sigma'], plant['horizon'],
                              plant['w'], threshold=plant['threshold'])
    assert rel(solver.snr().r2, reference.r2) < REF_TOL


def test_sigma_with_a_rounding_level_eigenvalue_has_rank_one():
    c, s = math.cos(0.5), math.sin(0.5)
    strong, weak = np.array([c, s]), np.array([-s, c])
    Sigma = 0.3 * np.outer(strong, strong) + 1e-17 * np.outer(weak, weak)
    Sigma = 0.5 * (Sigma + Sigma.T)
    plant = {'A': [[-1.0, 0.5], [0.0, -2.0]], 'Sigma': Sigma, 'horizon': 1.0, 'w': [1.0, 0.3]}
    assert noise_factor(Sigma).root.shape == (2, 1)
    with pytest.raises(ModelError, match='rank 1 of 2'):
        Model.create(**plant, B=weak[:, None])
    solver = solver_of(plant, B=strong[:, None])
    # The reference cuts the same eigenvalue (rounding of the data) at 1e-12 relative.
    sigma_pinv, rank = mpr.pinv_psd(mpr.as_mp_matrix(Sigma), mp.mpf('1e-12'))
    assert rank == 1
    b = mpr.as_mp_matrix(strong[:, None])
    weight = (b.T * sigma_pinv * b)[0, 0]
    assert solver.cache.effort.weight[0, 0] == pytest.approx(float(weight), rel=1e-14)
    W = mpr.gramian(mpr.as_mp_matrix(plant['A']), b * b.T / weight, 1.0)
    V = mpr.gramian(mpr.as_mp_matrix(plant['A']), mpr.as_mp_matrix(Sigma), 1.0)
    w = mpr.to_mp_vector(plant['w'])
    assert rel(solver.snr().r2, mpr.quadratic(w, W) / mpr.quadratic(w, V)) < 1e-12


@pytest.mark.parametrize('Sigma, words', [
    ([[0.0, 0.0], [0.0, 0.0]], 'is zero'),
    ([[0.25, 0.0], [0.0, -0.25]], 'must be positive definite or semidefinite'),
])
def test_zero_and_indefinite_sigma_are_refused(Sigma, words):
    for R in (None, [[1.0]]):
        with pytest.raises(ModelError) as info:
            Model.create(**{**MSD, 'Sigma': Sigma, 'R': R})
        assert info.value.field == 'system.Sigma' and words in info.value.reason
        assert 'positive definite' in info.value.reason


# -- 50-digit references -----------------------------------------------------------------


@pytest.mark.parametrize('plant', [MSD, PLANT3, {**MSD, 'R': [[3.0]]},
                                   {**MSD, 'B': [[1.0], [0.0]], 'R': [[2.0]]},
                                   {**PLANT3, 'B': [[1.0, 0.0], [0.0, 0.0], [0.0, 1.0]],
                                    'R': [[1.0, 0.2], [0.2, 0.5]]}],
                         ids=['msd', 'rank2-of-3', 'msd-R', 'msd-position-R', 'rank2-of-3-R'])
def test_semidefinite_sigma_matches_the_50_digit_reference(plant):
    solver = solver_of(plant)
    reference = reference_of(plant)
    snr = solver.snr()
    assert rel(snr.r2, reference.r2) < REF_TOL
    assert rel(snr.w_v_w, reference.v) < REF_TOL
    assert rel(snr.r2_zoh, reference.w_wzoh_w / reference.v) < REF_TOL
    assert rel(snr.r2_discrete, reference.w_wd_w / reference.v) < REF_TOL
    result = solver.min_energy(p1=0.9)
    expected = reference.min_energy(p1=0.9)
    for key in ('e_min', 'e_min_zoh', 'e_min_discrete', 'p0', 'shift'):
        assert rel(getattr(result, key), expected[key]) < 1e-11, key
    for key, estimate in (('e_min', result.rel_error_estimate),
                          ('e_min_zoh', result.rel_error_estimate_zoh),
                          ('e_min_discrete', result.rel_error_estimate_discrete)):
        assert rel(getattr(result, key), expected[key]) <= estimate, key
    if 'R' not in plant:
        # M = B^T Sigma^+ B: the energy is the divergence, so R_T^2 <= 1.
        assert snr.r2 <= 1.0 + 1e-13


def test_plans_of_a_semidefinite_plant_reach_their_shift_at_the_reference_energy():
    solver = solver_of(PLANT3)
    reference = reference_of(PLANT3)
    for mode in ('zoh', 'discrete'):
        plan = solver.plan(p1=0.9, mode=mode)
        energy, shift = reference.zoh_energy_and_shift(plan.u, mode)
        assert rel(plan.energy, energy) < 1e-12 and rel(plan.shift, shift) < 1e-12
        key = 'e_min_zoh' if mode == 'zoh' else 'e_min_discrete'
        assert rel(plan.e_min, reference.min_energy(p1=0.9)[key]) < 1e-11
    control = solver.matched_filter(p1=0.9)
    expected = reference.control(control.beta, 0.7)
    assert control.at([0.7])[0, 0] == pytest.approx(float(expected[0]), rel=1e-11)


def test_probability_at_energy_of_a_semidefinite_plant():
    solver = solver_of(PLANT3)
    result = solver.probability_at_energy(0.5)
    expected = reference_of(PLANT3).probability_at_energy(0.5)
    for key in ('p1_max', 'p1_min', 'z_shift'):
        assert rel(getattr(result, key), expected[key]) < 1e-11, key


def test_plan_of_velocity_noise_reaches_p1_on_the_simulated_chain():
    setup = prepare(solver_of(MSD), p1=0.9)
    checks = {check.name: check for check in check_halfspace(setup, 20000, seed=3)}
    # The simulated log-likelihood ratio of the paths is the energy: B^T Sigma^+ B is the
    # divergence (Girsanov inside range(Sigma)).
    checks.update({check.name: check for check in check_kl(setup, 20000, seed=3)})
    for name in ('halfspace_plan', 'halfspace_discrete_plan', 'halfspace_no_control',
                 'kl_continuous', 'kl_sampled_chain', 'kl_discrete_plan'):
        check = checks[name]
        assert check.passed and abs(check.value - check.expected) <= 4.0 * check.se, (
            name, check.value, check.expected, check.se)


# -- the limit Sigma + eps I -----------------------------------------------------------------


@settings(max_examples=25, deadline=None, database=None)
@given(seed=st.integers(0, 2 ** 32 - 1), explicit_r=st.booleans())
def test_sigma_plus_eps_converges_to_the_semidefinite_answer(seed, explicit_r):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 4))
    rank = int(rng.integers(1, n))
    A = rng.standard_normal((n, n)) - 0.5 * np.eye(n)
    G = rng.standard_normal((n, rank))
    Sigma = G @ G.T
    B = G @ rng.standard_normal((rank, 1)) if not explicit_r else rng.standard_normal((n, 1))
    plant = {'A': A, 'B': B, 'Sigma': 0.5 * (Sigma + Sigma.T), 'horizon': 1.0,
             'w': rng.standard_normal(n), 'R': [[1.0]] if explicit_r else None,
             'sample_time': 0.1}
    solver = solver_of(plant)
    limit = solver.min_energy(p1=0.9, p0=0.4)
    scale = float(np.trace(Sigma))
    # The chain's metric converges once eps is small against Sigma_d's weakest direction
    # (of order dt^(2k+1) for noise k integrators away); the continuous ones at once.
    weakest = np.linalg.eigvalsh(solver.cache.sampled(1.0, 0.1).chain.Sigma_d)[0] / 0.1 / scale
    keys = ('e_min', 'e_min_zoh') + (('e_min_discrete',) if weakest > 1e-6 else ())
    errors = []
    for eps in (1e-4, 1e-6):
        eps *= min(1.0, weakest) if weakest > 1e-6 else 1e-1
        perturbed = solver_of(plant, Sigma=plant['Sigma'] + eps * scale * np.eye(n))
        result = perturbed.min_energy(p1=0.9, p0=0.4)
        errors.append(max(rel(getattr(result, key), getattr(limit, key)) for key in keys))
    # O(eps): a hundredfold smaller eps moves the answer a hundredfold less (to rounding).
    assert errors[1] <= 0.05 * errors[0] + 1e-9, errors


# -- directions the noise never reaches ------------------------------------------------------


def decoupled_energy(shift):
    """``shift^2 / (2 w^T W_c w)`` for x1 of DECOUPLED: ``w^T W_c w = (1 - e^{-2T}) / 2``."""
    return shift * shift / (1.0 - math.exp(-2.0 * DECOUPLED['horizon']))


def every_query(solver, **direction):
    """Ask every query; return the list of (name, answer or the ModelError raised)."""
    queries = {
        'snr': lambda: solver.snr(**direction),
        'min_energy': lambda: solver.min_energy(p1=0.9, **direction),
        'min_energy_p0': lambda: solver.min_energy(p1=0.9, p0=0.4, **direction),
        'probability_0': lambda: solver.probability_at_energy(0.0, **direction),
        'probability': lambda: solver.probability_at_energy(1.0, **direction),
        'matched_filter': lambda: solver.matched_filter(p1=0.9, **direction),
        'plan_zoh': lambda: solver.plan(p1=0.9, mode='zoh', **direction),
        'plan_discrete': lambda: solver.plan(p1=0.9, mode='discrete', **direction),
    }
    answers = []
    for name, query in queries.items():
        try:
            answers.append((name, query()))
        except ModelError as error:
            answers.append((name, error))
    return answers


@pytest.mark.parametrize('threshold, probability', [(0.2, 0.0), (-0.1, 1.0), (0.0, 1.0)])
def test_every_query_of_an_unreached_direction_gives_the_deterministic_outcome(threshold,
                                                                               probability):
    solver = solver_of(DECOUPLED, threshold=threshold)
    for name, answer in every_query(solver):
        assert isinstance(answer, DeterministicTerminalError), (name, answer)
        outcome = answer.outcome
        assert isinstance(outcome, DeterministicOutcome)
        assert outcome.probability == probability and outcome.std_bound == 0.0
        assert outcome.mean == 0.0 and outcome.shift == threshold
        assert outcome.energy == pytest.approx(decoupled_energy(threshold), rel=1e-14)
        assert answer.field == 'w' and f'probability exactly {probability:g}' in answer.reason
        assert all(value is not None for value in outcome.to_dict().values())
    if threshold == 0.0:
        assert 'meets event.threshold exactly' in answer.reason


def test_deterministic_energy_against_the_50_digit_reference():
    error = every_query(solver_of(DECOUPLED))[0][1]
    expected = mpr.controllability_form(DECOUPLED['A'], DECOUPLED['B'], DECOUPLED['R'],
                                        DECOUPLED['horizon'], DECOUPLED['w'])
    assert error.outcome.w_wc_w == pytest.approx(float(expected), rel=1e-14)
    assert error.outcome.energy == pytest.approx(float(0.04 / (2 * expected)), rel=1e-14)


def test_zero_initial_covariance_adds_nothing_and_a_reaching_one_gives_the_gaussian_answer():
    zero = every_query(solver_of(DECOUPLED, P0=[[0.0, 0.0], [0.0, 0.0]]))
    assert all(isinstance(answer, DeterministicTerminalError) for _, answer in zero)
    assert 'P0 adds none' in zero[0][1].reason
    # P0 on x1: the variance is e^{-2T} P0_11 and the Gaussian answer holds.
    result = solver_of(DECOUPLED, P0=[[0.01, 0.0], [0.0, 0.0]]).min_energy(p1=0.9)
    expected = reference_of(DECOUPLED, P0=[[0.01, 0.0], [0.0, 0.0]],
                            sample_time=None).min_energy(p1=0.9)
    assert result.w_v_w == pytest.approx(0.01 * math.exp(-3.0), rel=1e-13)
    assert rel(result.e_min, expected['e_min']) < REF_TOL


def test_a_direction_neither_noise_nor_input_reaches():
    solver = solver_of({**DECOUPLED, 'A': [[-1.0, 0.0], [0.0, -2.0]], 'B': [[0.0], [1.0]],
                        'R': None})
    outcome = every_query(solver)[1][1].outcome
    assert not outcome.reachable and outcome.energy == math.inf and outcome.w_wc_w == 0.0
    assert 'no input moves w^T X_T' in outcome.reason


def test_a_mean_within_rounding_of_the_threshold_is_not_decided():
    # x1(T) = e^{-T} x0: its rounding is not resolved against a threshold set to it.
    x0 = 0.3
    threshold = math.exp(-DECOUPLED['horizon']) * x0
    with pytest.raises(NumericalLimitError, match='whether the event holds is not resolved'):
        solver_of(DECOUPLED, x0=[x0, 0.0], threshold=threshold).snr()
    outcome = every_query(solver_of(DECOUPLED, x0=[x0, 0.0], threshold=0.5 * threshold))[0][1]
    assert outcome.outcome.probability == 1.0


def test_other_directions_of_the_decoupled_plant_answer_and_name_the_missing_metric():
    solver = solver_of(DECOUPLED)
    snr = solver.snr(w=[1.0, 1.0])
    reference = reference_of(DECOUPLED, w=[1.0, 1.0], sample_time=None)
    assert rel(snr.r2, reference.r2) < REF_TOL and snr.r2_zoh > 0.0
    # The chain's noise never reaches x1, where B acts: no input has a finite divergence.
    assert snr.r2_discrete is None and 'discrete metric' in snr.sampled_reason
    result = solver.min_energy(p1=0.9, w=[1.0, 1.0])
    assert result.e_min_discrete is None and math.isfinite(result.e_min_zoh)


def test_a_tiny_resolved_variance_is_answered_right():
    # Position noise 1e-30: x1(T) has the variance 1e-30 (1 - e^{-2T}) / 2, resolved.
    plant = {**DECOUPLED, 'Sigma': [[1e-30, 0.0], [0.0, 0.5]]}
    solver = solver_of(plant)
    reference = mpr.Reference(plant['A'], plant['B'], plant['Sigma'], plant['horizon'],
                              plant['w'], threshold=plant['threshold'], R=plant['R'],
                              sample_time=plant['sample_time'])
    result = solver.min_energy(p1=0.9)
    expected = reference.min_energy(p1=0.9)
    for key in ('e_min', 'e_min_zoh', 'e_min_discrete', 'shift', 'r2'):
        assert rel(getattr(result, key), expected[key]) < 1e-11, key
    assert result.p0 == 0.0 and result.q0 == 1.0
    # Near the deterministic limit: the shift is the threshold, the energy its outcome's.
    assert result.e_min == pytest.approx(decoupled_energy(0.2), rel=1e-12)


def test_a_noise_direction_cut_as_rounding_bounds_its_standard_deviation():
    c, s = math.cos(0.5), math.sin(0.5)
    strong, weak = np.array([c, s]), np.array([-s, c])
    Sigma = 0.3 * np.outer(strong, strong) + 1e-17 * np.outer(weak, weak)
    plant = {'A': -np.eye(2), 'B': weak[:, None], 'R': [[1.0]], 'Sigma': 0.5 * (Sigma + Sigma.T),
             'horizon': 1.0, 'w': weak}
    outcome = every_query(solver_of(plant, threshold=0.2))[0][1].outcome
    # What the cut may carry: 2 k eps lambda_max(C) of the correlation matrix, at most.
    assert 0.0 < outcome.std_bound < 1e-7 and outcome.probability == 0.0
    with pytest.raises(NumericalLimitError, match='not resolved'):
        solver_of(plant, threshold=DETERMINISTIC_MARGIN * outcome.std_bound / 2).snr()


def test_every_answer_about_singular_noise_is_finite_or_a_reason():
    for plant in (MSD, PLANT3, DECOUPLED, {**MSD, 'B': [[1.0], [0.0]], 'R': [[2.0]]}):
        solver = solver_of(plant)
        for w in (None, [1.0] + [0.0] * (len(plant['A']) - 1), [0.3] * len(plant['A'])):
            for name, answer in every_query(solver, w=w):
                if isinstance(answer, ModelError):
                    assert answer.field and answer.reason, name
                    continue
                record = answer.to_dict() if hasattr(answer, 'to_dict') else {}
                for key, value in record.items():
                    if isinstance(value, float):
                        assert not math.isnan(value), (name, key)
                if hasattr(answer, 'u'):
                    assert np.isfinite(answer.u).all(), name


def test_effort_factor_of_a_singular_chain_keeps_the_admissible_inputs():
    # Two inputs, one inside the chain's noise and one outside: only the first is used.
    A = np.array([[-1.0, 0.0], [0.0, -2.0]])
    Sigma = np.array([[0.0, 0.0], [0.0, 0.5]])
    B = np.array([[1.0, 0.0], [0.0, 1.0]])
    model = Model.create(A=A, B=B, Sigma=Sigma, R=np.eye(2), horizon=1.0, w=[0.0, 1.0],
                         sample_time=0.1)
    sampled = Solver(model).cache.sampled(1.0, 0.1)
    chain = sampled.chain_effort
    assert chain.rank == 1
    np.testing.assert_allclose(chain.gain[0], 0.0, atol=1e-14)
    dense = effort_factor(sampled.chain.B_d[:, 1:], None, sigma_root=sampled.chain.Sigma_d_factor,
                          field='sample_time (Sigma_d)')
    # Entries that are zero in exact arithmetic come out at the rounding of the largest one.
    scale = float(np.abs(dense.gram_weight).max())
    np.testing.assert_allclose(chain.gram_weight, dense.gram_weight, rtol=1e-12,
                               atol=8 * np.finfo(float).eps * scale)


def test_feedback_of_velocity_noise_is_the_divergence_floor():
    # B M^+ B^T = Sigma: kappa = 1 wherever y moves (at t = T it neither moves nor diffuses).
    solver = solver_of(MSD)
    result = solver.feedback(p1=0.9).result
    assert result.kappa_constant and result.kappa_min == pytest.approx(1.0, rel=1e-12)
    floor = mpr.binary_kl(p1=0.9, p0=solver.min_energy(p1=0.9).p0)
    assert result.e_min_feedback == pytest.approx(float(floor), rel=1e-12)
    assert result.e_min_feedback < result.e_min


@pytest.mark.parametrize('weakest', [1e-6, 1e-9, 1e-12, 1e-14, 1e-15])
def test_a_small_eigenvalue_along_w_is_answered_right_or_refused_with_its_estimate(weakest):
    # Positive definite, but its Cholesky pivot cancels: along the weak direction the form
    # carries the factorization's backward error, eps ||Sigma|| against weakest.
    c, s = math.cos(0.5), math.sin(0.5)
    strong, weak = np.array([c, s]), np.array([-s, c])
    Sigma = np.outer(strong, strong) + weakest * np.outer(weak, weak)
    Sigma = 0.5 * (Sigma + Sigma.T)
    plant = {'A': -np.eye(2), 'B': [[1.0], [0.0]], 'R': [[1.0]], 'Sigma': Sigma,
             'horizon': 1.0, 'threshold': 0.1}
    for w in (weak, strong):
        reference = mpr.Reference(plant['A'], plant['B'], Sigma, 1.0, w, threshold=0.1,
                                  R=plant['R'])
        try:
            result = solver_of(plant, w=w).min_energy(p1=0.9, p0=0.4)
        except NumericalLimitError as error:
            assert error.rel_error_estimate > 1e-6 and 'estimated relative error' in error.reason
            assert w is weak
            continue
        assert rel(result.e_min, reference.min_energy(p1=0.9, p0=0.4)['e_min']) <= (
            result.rel_error_estimate)
