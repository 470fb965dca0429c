"""Check 4: random admissible inputs never cost less than E_min."""

import dataclasses

from qeelgs_ros.validation.optimality import check_optimality


def test_check_4_optimality(setup):
    (check,) = check_optimality(setup, trials=60, seed=0)
    assert check.passed and check.value >= 0
    assert check.value < 1e-3 * setup.energy.e_min  # the perturbed optimum comes close


def test_check_4_fails_when_e_min_is_too_high(setup):
    wrong = dataclasses.replace(setup, energy=dataclasses.replace(
        setup.energy, e_min=1.01 * setup.energy.e_min))
    (check,) = check_optimality(wrong, trials=60, seed=0)
    assert not check.passed and check.value < 0
