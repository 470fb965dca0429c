"""Fixtures of the validation tests: the drone request p0 = 0.7 -> p1 = 0.9."""

import pytest
from qeelgs_ros.engine import Model, Solver
from qeelgs_ros.validation import prepare
from validation_cases import DRONE


@pytest.fixture(scope='module')
def setup():
    """Return the drone's :class:`ValidationSetup` for p0 = 0.7 -> p1 = 0.9."""
    return prepare(Solver(Model.create(**DRONE)), p1=0.9, p0=0.7)
