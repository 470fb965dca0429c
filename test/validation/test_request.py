"""The request being validated: threshold for p0, a sample time when there is none."""

import math

import pytest
from qeelgs_ros.engine import Model, Solver
from qeelgs_ros.validation.request import DEFAULT_STEPS, prepare
from validation_cases import DRONE


def test_prepare_sets_the_threshold_for_p0(setup):
    model = setup.model
    assert setup.baseline.p == 0.7 and setup.target.p == 0.9
    # a = w^T Psi x0 - Phi^-1(p0) sqrt(v), and the engine then computes p0 itself.
    assert model.threshold == pytest.approx(-0.5244005127080407 * math.sqrt(1.0 / 3.0), rel=1e-12)
    assert Solver(model).min_energy(p1=0.9).p0 == pytest.approx(0.7, abs=1e-14)
    assert setup.energy.e_min == pytest.approx(1.1465554336230215, rel=1e-12)  # ERRATA 1


def test_prepare_picks_a_sample_time_when_there_is_none():
    model = Model.create(**dict(DRONE, sample_time=None))
    setup = prepare(Solver(model), p1=0.8)
    assert setup.sample_time == pytest.approx(model.horizon / DEFAULT_STEPS)
    assert any('no sample time' in note for note in setup.notes)
    assert setup.baseline.p == pytest.approx(0.5)
