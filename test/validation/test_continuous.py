"""Check 2: the continuous matched filter on a fine grid (and check 3 with a wrong control)."""

import math

from qeelgs_ros.validation import check_kl
from qeelgs_ros.validation.continuous import BIAS_FRACTION, check_continuous, fine_grid
from validation_cases import assert_all_pass, names, PATHS


def test_check_2_continuous(setup):
    (check,) = check_continuous(setup, PATHS, seed=0)
    assert_all_pass([check])
    grid = fine_grid(setup, PATHS)
    assert grid.steps >= 2 * setup.steps
    assert grid.bias_probability <= BIAS_FRACTION * math.sqrt(0.09 / PATHS)


class _Scaled:
    """A continuous control scaled by a factor (a wrong matched filter)."""

    def __init__(self, control, factor):
        self.control, self.factor = control, factor

    def at(self, times):
        return self.factor * self.control.at(times)


def test_check_2_and_3_fail_for_a_mis_scaled_control(setup):
    control = _Scaled(setup.solver.matched_filter(**setup.probabilities), 0.8)
    (check,) = check_continuous(setup, PATHS, seed=0, control=control)
    assert not check.passed
    kl = names(check_kl(setup, PATHS, seed=0, control=control))['kl_continuous']
    assert not kl.passed  # 0.64 E_min
