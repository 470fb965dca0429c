"""Check 3: the KL-energy identity on the fine grid and on the sampled chain."""

import dataclasses
import math

import pytest
from qeelgs_ros.engine import Model, Solver
from qeelgs_ros.validation import check_sampling, prepare
from qeelgs_ros.validation.kl import check_kl
from validation_cases import assert_all_pass, names, PATHS


def test_check_3_kl_energy_identity(setup):
    checks = names(check_kl(setup, PATHS, seed=0))
    assert_all_pass(checks.values())
    kl = checks['kl_continuous']
    assert kl.expected == setup.energy.e_min
    assert kl.se == pytest.approx(math.sqrt(2 * setup.energy.e_min / PATHS), rel=0.05)
    # Drone: the chain metric M_d equals dt M, so both discrete energies agree (ERRATA 3).
    assert checks['kl_sampled_chain'].expected == pytest.approx(setup.energy.e_min_zoh, rel=1e-9)
    assert checks['kl_discrete_plan'].expected == setup.energy.e_min_discrete


def test_check_3_fails_for_a_wrong_energy(setup):
    wrong = dataclasses.replace(setup, energy=dataclasses.replace(
        setup.energy, e_min=1.1 * setup.energy.e_min))
    assert not names(check_kl(wrong, PATHS, seed=0))['kl_continuous'].passed


def test_stiff_plant_separates_the_two_discrete_energies():
    """ERRATA 3: the chain KL metric and the continuous energy of ZOH inputs differ."""
    stiff = Model.create(A=[[-50.0, 0.0], [1.0, -0.2]], B=[[50.0], [0.0]],
                         Sigma=[[1.0, 0.0], [0.0, 0.01]], horizon=2.0, w=[0.0, 1.0],
                         sample_time=0.05)
    setup = prepare(Solver(stiff), p1=0.9, p0=0.6)
    energy = setup.energy
    assert energy.e_min_discrete < 0.8 * energy.e_min < energy.e_min_zoh
    checks = names(check_kl(setup, 5000, seed=2))
    assert_all_pass(checks.values())
    plan = setup.solver.plan(**setup.probabilities)
    assert checks['kl_sampled_chain'].expected < 0.8 * plan.energy
    assert checks['kl_discrete_plan'].expected == energy.e_min_discrete
    assert_all_pass(check_sampling(setup))
