"""Check 1: the halfspace probability under the plans and without control."""

import math

import pytest
from qeelgs_ros.engine import Model, Solver
from qeelgs_ros.params import load_model
from qeelgs_ros.validation import prepare
from qeelgs_ros.validation.halfspace import check_halfspace
from qeelgs_ros.validation.outcome import MIN_EVENTS
from validation_cases import assert_all_pass, DRONE, names, PATHS


def test_check_1_halfspace(setup):
    checks = names(check_halfspace(setup, PATHS, seed=0))
    assert_all_pass(checks.values())
    assert checks['halfspace_plan'].expected == 0.9
    assert checks['halfspace_no_control'].expected == 0.7
    plan = checks['halfspace_plan']
    assert plan.se == pytest.approx(math.sqrt(plan.value * (1 - plan.value) / PATHS))


def test_check_1_fails_for_a_mis_scaled_plan(setup):
    """0.8 u* reaches only Phi(z0 + 0.8 gap) = 0.871: about 11 SE below p1 at 20000 paths."""
    plan = setup.solver.plan(**setup.probabilities)
    checks = names(check_halfspace(setup, PATHS, seed=0, inputs=0.8 * plan.u))
    assert not checks['halfspace_plan'].passed
    assert not checks['halfspace_quantile_gap'].passed
    assert checks['halfspace_no_control'].passed
    assert checks['halfspace_plan'].value == pytest.approx(0.8708, abs=0.01)


def test_random_initial_state_model():
    model = load_model('config/planar_base.yaml')
    setup = prepare(Solver(model), p1=0.95)
    assert_all_pass(check_halfspace(setup, PATHS, seed=4))


def test_check_1_is_inconclusive_for_a_tail_target_with_too_few_paths():
    """q1 = 1e-7 at 2000 paths: no event is expected, so nothing is decided; 1e8 paths would."""
    setup = prepare(Solver(Model.create(**DRONE)), q1=1e-7, p0=0.5)
    checks = names(check_halfspace(setup, 2000, seed=0))
    for name in ('halfspace_plan', 'halfspace_discrete_plan', 'halfspace_quantile_gap'):
        assert checks[name].status == 'inconclusive' and not checks[name].passed, name
        assert checks[name].paths_needed == pytest.approx(MIN_EVENTS / 1e-7, rel=1e-6), name
        assert f'--paths {checks[name].paths_needed}' in checks[name].detail
    # p0 = 0.5 is decided at 2000 paths.
    assert checks['halfspace_no_control'].status == 'pass'
