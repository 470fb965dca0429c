"""The minimization step of the Bellman recursion against brute force and between its searches."""

import numpy as np
import pytest
from qeelgs_ros.engine import feedback_minimize
from qeelgs_ros.engine.feedback_grid import Grid


@pytest.mark.parametrize('size', [1, 2, 5, 64, 601])
@pytest.mark.parametrize('gain', [1e-4, 0.01, 0.5])
def test_bisection_minimizer_equals_the_brute_force_one(size, gain):
    grid = Grid(start=-3.0, step=0.01, size=size)
    z = grid.points
    rng = np.random.default_rng(size)
    # Nonconvex rows: a give-up step, a random walk, a smooth ramp.
    values = np.stack([5.0 * (z < 0) * np.exp(-z ** 2) + 0.1 * np.sin(7.0 * z),
                       0.05 * np.cumsum(rng.standard_normal(size)), 3.0 * np.tanh(z)])
    cost = values[:, np.newaxis, :] + (z[:, np.newaxis] - z[np.newaxis, :]) ** 2 / (2 * gain)
    np.testing.assert_array_equal(feedback_minimize._monotone_argmin(values, grid.step, gain),
                                  np.argmin(cost, axis=2))


@pytest.mark.parametrize('gain', [1e-3, 0.05, 0.5])
def test_both_searches_of_the_minimization_agree(monkeypatch, gain):
    grid = Grid(start=-9.0, step=0.01, size=1801)
    z = grid.points
    values = np.stack([8.0 * (z < 0) * np.exp(-0.3 * z ** 2), 1.5 * (1.0 - np.tanh(z))])
    monkeypatch.setattr(feedback_minimize, 'WINDOW_LIMIT', 10 ** 9)
    window = feedback_minimize.minimize(grid, values, gain)
    monkeypatch.setattr(feedback_minimize, 'WINDOW_LIMIT', 1)
    bisection = feedback_minimize.minimize(grid, values, gain)
    for first, second in zip(window, bisection):
        np.testing.assert_array_equal(first, second)
