"""
The validation checks: small seeded versions pass on the engine, and fail on wrong input.

Each statistical check passes within 4 SE; with fixed seeds the outcomes are
repeatable.  "Fails" tests feed a deliberately wrong plan, control or energy
through the check functions' parameters (never by patching the engine).
"""

import dataclasses
import json
import math

import numpy as np
import pytest
from qeelgs_ros.engine import Model, ModelError, Solver
from qeelgs_ros.params.config import load_model
from qeelgs_ros.validation import checks as v

PATHS = 20_000
DRONE = {'A': [[0.0, 1.0], [0.0, 0.0]], 'B': [[0.0], [1.0]],
         'Sigma': [[0.25, 0.0], [0.0, 0.25]], 'horizon': 1.0, 'w': [1.0, 0.0],
         'sample_time': 0.1}
#: Like the paper's reference script: n = 3, m = 2, stable, Sigma = 0.2 I.
REFERENCE = {'A': [[-0.5, 1.0, 0.0], [0.0, -1.0, 0.5], [0.0, 0.0, -2.0]],
             'B': [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]], 'Sigma': (0.2 * np.eye(3)).tolist(),
             'horizon': 1.0, 'w': [1.0, 0.0, 0.0], 'sample_time': 0.05}


@pytest.fixture(scope='module')
def setup():
    return v.prepare(Solver(Model.create(**DRONE)), p1=0.9, p0=0.7)


def _names(checks):
    return {check.name: check for check in checks}


def _assert_all_pass(checks):
    failed = [(c.name, c.value, c.expected, c.se, c.detail) for c in checks if not c.passed]
    assert not failed, failed


def test_prepare_sets_the_threshold_for_p0(setup):
    model = setup.model
    assert setup.baseline.p == 0.7 and setup.target.p == 0.9
    # a = w^T Psi x0 - Phi^-1(p0) sqrt(v), and the engine then computes p0 itself.
    assert model.threshold == pytest.approx(-0.5244005127080407 * math.sqrt(1.0 / 3.0), rel=1e-12)
    assert Solver(model).min_energy(p1=0.9).p0 == pytest.approx(0.7, abs=1e-14)
    assert setup.energy.e_min == pytest.approx(1.1465554336230215, rel=1e-12)  # ERRATA 1


def test_prepare_picks_a_sample_time_when_there_is_none():
    model = Model.create(**dict(DRONE, sample_time=None))
    setup = v.prepare(Solver(model), p1=0.8)
    assert setup.sample_time == pytest.approx(model.horizon / v.DEFAULT_STEPS)
    assert any('no sample time' in note for note in setup.notes)
    assert setup.baseline.p == pytest.approx(0.5)


def test_check_1_halfspace(setup):
    checks = _names(v.check_halfspace(setup, PATHS, seed=0))
    _assert_all_pass(checks.values())
    assert checks['halfspace_plan'].expected == 0.9
    assert checks['halfspace_no_control'].expected == 0.7
    plan = checks['halfspace_plan']
    assert plan.se == pytest.approx(math.sqrt(plan.value * (1 - plan.value) / PATHS))


def test_check_1_fails_for_a_mis_scaled_plan(setup):
    """0.8 u* reaches only Phi(z0 + 0.8 gap) = 0.871: about 11 SE below p1 at 20000 paths."""
    plan = setup.solver.plan(**setup.probabilities)
    checks = _names(v.check_halfspace(setup, PATHS, seed=0, inputs=0.8 * plan.u))
    assert not checks['halfspace_plan'].passed
    assert not checks['halfspace_quantile_gap'].passed
    assert checks['halfspace_no_control'].passed
    assert checks['halfspace_plan'].value == pytest.approx(0.8708, abs=0.01)


def test_check_2_continuous(setup):
    (check,) = v.check_continuous(setup, PATHS, seed=0)
    _assert_all_pass([check])
    grid = v.fine_grid(setup, PATHS)
    assert grid.steps >= 2 * setup.steps
    assert grid.bias_probability <= v.BIAS_FRACTION * math.sqrt(0.09 / PATHS)


class _Scaled:
    """A continuous control scaled by a factor (a wrong matched filter)."""

    def __init__(self, control, factor):
        self.control, self.factor = control, factor

    def at(self, times):
        return self.factor * self.control.at(times)


def test_check_2_and_3_fail_for_a_mis_scaled_control(setup):
    control = _Scaled(setup.solver.matched_filter(**setup.probabilities), 0.8)
    (check,) = v.check_continuous(setup, PATHS, seed=0, control=control)
    assert not check.passed
    kl = _names(v.check_kl(setup, PATHS, seed=0, control=control))['kl_continuous']
    assert not kl.passed  # 0.64 E_min


def test_check_3_kl_energy_identity(setup):
    checks = _names(v.check_kl(setup, PATHS, seed=0))
    _assert_all_pass(checks.values())
    kl = checks['kl_continuous']
    assert kl.expected == setup.energy.e_min
    assert kl.se == pytest.approx(math.sqrt(2 * setup.energy.e_min / PATHS), rel=0.05)
    # Drone: the chain metric M_d equals dt M, so both discrete energies agree (ERRATA 3).
    assert checks['kl_sampled_chain'].expected == pytest.approx(setup.energy.e_min_zoh, rel=1e-9)
    assert checks['kl_discrete_plan'].expected == setup.energy.e_min_discrete


def test_check_3_fails_for_a_wrong_energy(setup):
    wrong = dataclasses.replace(setup, energy=dataclasses.replace(
        setup.energy, e_min=1.1 * setup.energy.e_min))
    assert not _names(v.check_kl(wrong, PATHS, seed=0))['kl_continuous'].passed


def test_check_4_optimality(setup):
    (check,) = v.check_optimality(setup, trials=60, seed=0)
    assert check.passed and check.value >= 0
    assert check.value < 1e-3 * setup.energy.e_min  # the perturbed optimum comes close


def test_check_4_fails_when_e_min_is_too_high(setup):
    wrong = dataclasses.replace(setup, energy=dataclasses.replace(
        setup.energy, e_min=1.01 * setup.energy.e_min))
    (check,) = v.check_optimality(wrong, trials=60, seed=0)
    assert not check.passed and check.value < 0


def test_check_5_events(setup):
    checks = _names(v.check_events(setup, PATHS, seed=0))
    _assert_all_pass(checks.values())
    margins = [item['margin'] for item in v.interval_energies(setup)]
    assert all(m >= 0 for m in margins)
    assert margins == sorted(margins, reverse=True)  # longer intervals approach the halfspace
    ball = v.ball_energy(setup)
    assert ball['energy'] >= ball['bound'] > 0
    # max_w R^2 = lambda_max(V^-1/2 W V^-1/2) = 1 for the drone (Lemma 1's bound uses it).
    assert ball['r2_max'] == pytest.approx(1.0, rel=1e-9)


def test_checks_1_and_5_when_the_probability_is_lowered():
    setup = v.prepare(Solver(Model.create(**DRONE)), p1=0.3, p0=0.7)
    assert setup.energy.z_gap < 0
    _assert_all_pass(v.check_halfspace(setup, PATHS, seed=1))
    _assert_all_pass(v.check_events(setup, PATHS, seed=1))


def test_check_6_stress(setup):
    checks = _names(v.check_stress(setup, PATHS, seed=0, directions=3))
    _assert_all_pass(checks.values())
    assert set(checks) == {'random_directions', 'near_singular_M', 'truncated_M',
                           'weak_direction', 'unreachable_direction',
                           'random_initial_no_control', 'random_initial_plan'}
    assert 'rank used 1 of 2' in checks['truncated_M'].detail
    assert 'rank used 2 of 2' in checks['near_singular_M'].detail
    # The random initial state changes p0 (ERRATA 4): not the 0.7 of "V_T unchanged".
    assert abs(checks['random_initial_no_control'].expected - 0.7) > 0.05


def test_check_7_sampling_claims_of_the_paper(setup):
    curve = v.sampling_curve(setup)
    assert curve.rule == pytest.approx(0.2)  # ERRATA 2: 0.2/||A|| = 0.2 s, not 0.1 s
    zoh, _ = curve.at_steps(5)
    assert zoh / curve.e_min == pytest.approx(1.0101, abs=1e-4)  # +1.0 % at 0.2 s
    zoh, _ = curve.at_steps(2)
    assert zoh / curve.e_min == pytest.approx(1.0667, abs=1e-3)  # +6.7 % at 0.5 s
    assert np.all(curve.zoh >= curve.e_min)
    checks = _names(v.check_sampling(setup, curve))
    _assert_all_pass(checks.values())
    assert checks['sampling_zoh'].value == pytest.approx(1.0101, abs=1e-4)


def test_reference_like_system_checks_1_to_3():
    setup = v.prepare(Solver(Model.create(**REFERENCE)), p1=0.9, p0=0.7)
    cache = {}
    checks = (v.check_halfspace(setup, PATHS, seed=3, cache=cache)
              + v.check_continuous(setup, PATHS, seed=3, cache=cache)
              + v.check_kl(setup, PATHS, seed=3, cache=cache))
    _assert_all_pass(checks)


def test_random_initial_state_model():
    model = load_model('config/planar_base.yaml')
    setup = v.prepare(Solver(model), p1=0.95)
    _assert_all_pass(v.check_halfspace(setup, PATHS, seed=4))


def test_run_validation_report_and_determinism():
    solver = Solver(Model.create(**DRONE))
    calls = []
    report = v.run_validation(solver, p1=0.9, p0=0.7, paths=5000, seed=5,
                              checks=(1, 2, 3, 7), progress=lambda *a: calls.append(a))
    assert report.passed
    assert {c.number for c in report.checks} == {1, 2, 3, 7}
    record = json.loads(json.dumps(report.to_dict(), allow_nan=False))
    assert record['passed'] is True
    for item in record['checks']:
        assert {'name', 'passed', 'value', 'expected', 'se'} <= set(item)
    fractions = [call[0] for call in calls]
    assert fractions == sorted(fractions) and fractions[-1] == 1.0
    again = v.run_validation(solver, p1=0.9, p0=0.7, paths=5000, seed=5, checks=(1, 2, 3, 7))
    assert again.checks == report.checks
    other = v.run_validation(solver, p1=0.9, p0=0.7, paths=5000, seed=6, checks=(1,))
    assert other.check('halfspace_plan').value != report.check('halfspace_plan').value
    # A check's numbers do not depend on which other checks run.
    alone = v.run_validation(solver, p1=0.9, p0=0.7, paths=5000, seed=5, checks=(3,))
    assert alone.check('kl_continuous') == report.check('kl_continuous')
    assert 'histograms' in report.data and 'sampling' in report.data


def test_run_validation_rejects_bad_input():
    solver = Solver(Model.create(**DRONE))
    with pytest.raises(ModelError, match='checks'):
        v.run_validation(solver, p1=0.9, checks=(8,))
    with pytest.raises(ModelError, match='paths'):
        v.run_validation(solver, p1=0.9, paths=0)
    with pytest.raises(ModelError, match='p1'):
        v.run_validation(solver, p1=1.5)
    with pytest.raises(ModelError, match='p1'):
        v.run_validation(solver)


def test_validate_quick_for_the_action():
    solver = Solver(Model.create(**DRONE))
    feedback = []
    result = v.validate_quick(solver, p1=0.9, p0=0.7, paths=PATHS, seed=0,
                              progress=lambda *a: feedback.append(a))
    assert result.passed and all(result.check_passed)
    assert result.p1_expected == 0.9 and result.p0_expected == 0.7
    assert result.energy == pytest.approx(1.1465554336230215, rel=1e-12)
    assert abs(result.kl_estimate - result.energy) < 4 * result.kl_se
    assert len(result.check_names) == len(result.check_passed) == 8
    record = result.to_dict()
    for key in ('p1_expected', 'p1_estimate', 'p1_se', 'p0_expected', 'p0_estimate', 'p0_se',
                'p1_continuous_estimate', 'p1_continuous_se', 'energy', 'kl_estimate', 'kl_se',
                'check_names', 'check_passed', 'passed', 'paths'):
        assert key in record
    json.dumps(record, allow_nan=False)
    # Feedback: the fraction grows to 1 and the estimate shown is always that of p1.
    assert [f[0] for f in feedback] == sorted(f[0] for f in feedback)
    assert feedback[-1][0] == 1.0
    assert all(abs(f[1] - 0.9) < 0.05 for f in feedback)
    assert feedback[-1][1] == result.p1_estimate


def test_cancel_between_chunks():
    solver = Solver(Model.create(**DRONE))
    seen = []

    def should_stop():
        return len(seen) >= 2
    with pytest.raises(v.Stopped) as info:
        v.validate_quick(solver, p1=0.9, p0=0.7, paths=200_000, seed=0,
                         progress=lambda *a: seen.append(a), should_stop=should_stop)
    assert info.value.checks == ()
    assert info.value.partial is not None and not info.value.partial.complete


def test_stiff_plant_separates_the_two_discrete_energies():
    """ERRATA 3: the chain KL metric and the continuous energy of ZOH inputs differ."""
    stiff = Model.create(A=[[-50.0, 0.0], [1.0, -0.2]], B=[[50.0], [0.0]],
                         Sigma=[[1.0, 0.0], [0.0, 0.01]], horizon=2.0, w=[0.0, 1.0],
                         sample_time=0.05)
    setup = v.prepare(Solver(stiff), p1=0.9, p0=0.6)
    energy = setup.energy
    assert energy.e_min_discrete < 0.8 * energy.e_min < energy.e_min_zoh
    checks = _names(v.check_kl(setup, 5000, seed=2))
    _assert_all_pass(checks.values())
    plan = setup.solver.plan(**setup.probabilities)
    assert checks['kl_sampled_chain'].expected < 0.8 * plan.energy
    assert checks['kl_discrete_plan'].expected == energy.e_min_discrete
    _assert_all_pass(v.check_sampling(setup))
