"""Check 7: the sampled energies against E_min and the rule of thumb."""

import numpy as np
import pytest
from qeelgs_ros.validation.sampling import check_sampling, sampling_curve
from validation_cases import assert_all_pass, names


def test_check_7_sampling_claims_of_the_paper(setup):
    curve = sampling_curve(setup)
    assert curve.rule == pytest.approx(0.2)  # ERRATA 2: 0.2/||A|| = 0.2 s, not 0.1 s
    zoh, _ = curve.at_steps(5)
    assert zoh / curve.e_min == pytest.approx(1.0101, abs=1e-4)  # +1.0 % at 0.2 s
    zoh, _ = curve.at_steps(2)
    assert zoh / curve.e_min == pytest.approx(1.0667, abs=1e-3)  # +6.7 % at 0.5 s
    assert np.all(curve.zoh >= curve.e_min)
    checks = names(check_sampling(setup, curve))
    assert_all_pass(checks.values())
    assert checks['sampling_zoh'].value == pytest.approx(1.0101, abs=1e-4)
