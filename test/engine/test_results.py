"""The result records: JSON-safe values and the published key order."""

import math

import numpy as np

from qeelgs_ros.engine import Model, Solver
from qeelgs_ros.engine.results import json_safe

DRONE = Model.create(A=[[0, 1], [0, 0]], B=[[0], [1]], Sigma=0.25 * np.eye(2), w=[1, 0],
                     horizon=1.0)


def test_json_safe_turns_non_finite_numbers_into_none():
    assert json_safe({'a': math.inf, 'b': [np.float64(-math.inf), math.nan], 'c': (1, 2.5)}) \
        == {'a': None, 'b': [None, None], 'c': [1, 2.5]}
    assert json_safe(np.arange(3)) == [0, 1, 2]


def test_energy_and_snr_records_keep_their_published_key_order():
    solver = Solver(DRONE)
    energy = list(solver.min_energy(p1=0.9, p0=0.7).to_dict())
    assert energy[:13] == ['feasible', 'e_min', 'r2', 'p0', 'q0', 'p1', 'q1', 'z_gap', 'beta',
                           'shift', 'w_wc_w', 'w_v_w', 'horizon']
    snr = list(solver.snr().to_dict())
    assert snr[:5] == ['r2', 'w_wc_w', 'w_v_w', 'reachable', 'horizon']
    assert len(set(energy)) == len(energy) and len(set(snr)) == len(snr)
