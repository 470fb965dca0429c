"""Check 6: random directions and stress plants."""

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
