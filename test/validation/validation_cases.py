"""
Plants and helpers shared by the tests of the validation checks.

Each statistical check passes within 4 SE; with fixed seeds the outcomes are
repeatable.  "Fails" tests feed a deliberately wrong plan, control or energy
through the check functions' parameters (never by patching the engine).
"""

import numpy as np

#: Paths per simulation of the small seeded checks.
PATHS = 20_000
DRONE = {'A': [[0.0, 1.0], [0.0, 0.0]], 'B': [[0.0], [1.0]],
         'Sigma': [[0.25, 0.0], [0.0, 0.25]], 'horizon': 1.0, 'w': [1.0, 0.0],
         'sample_time': 0.1}
#: Like the paper's reference script: n = 3, m = 2, stable, Sigma = 0.2 I.
REFERENCE = {'A': [[-0.5, 1.0, 0.0], [0.0, -1.0, 0.5], [0.0, 0.0, -2.0]],
             'B': [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]], 'Sigma': (0.2 * np.eye(3)).tolist(),
             'horizon': 1.0, 'w': [1.0, 0.0, 0.0], 'sample_time': 0.05}


def names(checks):
    """Return the checks by name."""
    return {check.name: check for check in checks}


def assert_all_pass(checks):
    """Fail with name, value, expected, SE and detail of every check that did not pass."""
    failed = [(c.name, c.value, c.expected, c.se, c.detail) for c in checks if not c.passed]
    assert not failed, failed
