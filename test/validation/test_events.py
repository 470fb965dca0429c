"""Check 5: interval and ball events against the halfspace bound."""

import pytest
from qeelgs_ros.engine import Model, Solver
from qeelgs_ros.validation import check_halfspace, prepare
from qeelgs_ros.validation.events import ball_energy, check_events, interval_energies
from validation_cases import assert_all_pass, DRONE, names, PATHS


def test_check_5_events(setup):
    checks = names(check_events(setup, PATHS, seed=0))
    assert_all_pass(checks.values())
    margins = [item.margin for item in interval_energies(setup)]
    assert all(m >= 0 for m in margins)
    assert margins == sorted(margins, reverse=True)  # longer intervals approach the halfspace
    ball = ball_energy(setup)
    assert ball.energy >= ball.bound > 0
    # max_w R^2 = lambda_max(V^-1/2 W V^-1/2) = 1 for the drone (Lemma 1's bound uses it).
    assert ball.r2_max == pytest.approx(1.0, rel=1e-9)


def test_checks_1_and_5_when_the_probability_is_lowered():
    setup = prepare(Solver(Model.create(**DRONE)), p1=0.3, p0=0.7)
    assert setup.energy.z_gap < 0
    assert_all_pass(check_halfspace(setup, PATHS, seed=1))
    assert_all_pass(check_events(setup, PATHS, seed=1))
