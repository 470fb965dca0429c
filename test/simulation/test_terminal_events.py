"""
Event indicators of the terminal state.

Statistical assertions use 5 standard errors (a false alarm about once in
1.7 million runs per assertion); all seeds are fixed, so a run is repeatable.
"""

import numpy as np
from qeelgs_ros import simulation as mc


def test_indicators():
    points = np.array([[0.0, 0.0], [1.0, 0.0], [2.5, 0.0], [0.0, 3.0]])
    w = np.array([1.0, 0.0])
    assert mc.halfspace(w, 1.0)(points).tolist() == [False, True, True, False]
    assert mc.interval(w, 0.5, 2.0)(points).tolist() == [False, True, False, False]
    assert mc.interval(w, 0.5, 2.0, complement=True)(points).tolist() == [True, False, True, True]
    factor = np.diag([1.0, 2.0])
    inside = mc.ellipsoid(np.zeros(2), factor, 1.5)(points).tolist()
    assert inside == [True, True, False, True]
    assert mc.ellipsoid(np.zeros(2), factor, 1.5, complement=True)(points).tolist() == [
        False, False, True, False]
