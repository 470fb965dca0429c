"""Fixtures of the simulator tests: the drone and its exact chain at dt = 0.1 s."""

import pytest
from qeelgs_ros.engine import Model, Solver

SIGMA2 = 0.25
DRONE = {'A': [[0.0, 1.0], [0.0, 0.0]], 'B': [[0.0], [1.0]],
         'Sigma': [[SIGMA2, 0.0], [0.0, SIGMA2]], 'horizon': 1.0, 'w': [1.0, 0.0],
         'sample_time': 0.1}


@pytest.fixture(scope='module')
def drone():
    """Return the drone's model, solver and ZOH chain."""
    model = Model.create(**DRONE)
    solver = Solver(model)
    chain = solver.cache.sampled(model.horizon, model.sample_time).chain
    return model, solver, chain
