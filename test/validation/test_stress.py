"""Check 6: random directions and stress plants."""

import numpy as np
from qeelgs_ros.engine import Model, Solver
from qeelgs_ros.validation import prepare
from qeelgs_ros.validation.stress import check_stress
from validation_cases import assert_all_pass, names, PATHS


def test_check_6_stress(setup):
    checks = names(check_stress(setup, PATHS, seed=0, directions=3))
    assert_all_pass(checks.values())
    assert set(checks) == {'random_directions', 'near_singular_M', 'truncated_M',
                           'weak_direction', 'unreachable_direction',
                           'random_initial_no_control', 'random_initial_plan'}
    assert 'rank used 2 of 2' in checks['truncated_M'].detail  # rank from B alone
    assert 'rank used 2 of 2' in checks['near_singular_M'].detail
    # The random initial state changes p0 (ERRATA 4): not the 0.7 of "V_T unchanged".
    assert abs(checks['random_initial_no_control'].expected - 0.7) > 0.05


def _velocity_noise_setup(Sigma, B):
    """Return the validation set-up of a plant whose noise enters the velocities only."""
    model = Model.create(A=[[0.0, 1.0, 0.0], [-1.0, -0.4, 0.2], [0.0, 0.3, -0.5]], B=B,
                         Sigma=Sigma, w=[1.0, 0.0, 0.0], threshold=0.1, x0=[0.0, 0.0, 0.0],
                         horizon=2.0, sample_time=0.05)
    return prepare(Solver(model), p1=0.9)


def test_check_6_draws_the_parallel_input_inside_the_range_of_a_singular_sigma():
    # range(Sigma) = span(e2, e3): the extra input can lean towards e3 and stay inside it.
    setup = _velocity_noise_setup(np.diag([0.0, 0.2, 0.1]), [[0.0], [1.0], [0.0]])
    checks = names(check_stress(setup, PATHS, seed=1, directions=1))
    assert_all_pass(checks.values())
    assert 'near_singular_M' in checks
    # At cond(M) ~ 1e18 the engine may refuse the plant with its estimate: then it says so.
    assert 'truncated_M' in checks or (
        'truncated_M: refused by the engine' in checks['weak_direction'].detail)


def test_check_6_says_when_no_parallel_input_fits_inside_a_singular_sigma():
    # range(Sigma) = span(e2) = span(b_1): no second input direction without an explicit R.
    setup = _velocity_noise_setup(np.diag([0.0, 0.2, 0.0]), [[0.0], [1.0], [0.0]])
    checks = names(check_stress(setup, PATHS, seed=1, directions=1))
    assert_all_pass(checks.values())
    assert not {'near_singular_M', 'truncated_M'} & set(checks)
    assert 'near_singular_M: not applicable' in checks['weak_direction'].detail
