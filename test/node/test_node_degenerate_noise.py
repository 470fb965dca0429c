"""
A singular Sigma in the node: from the parameter file, and changed at run time.

The node runs on ``config/mass_spring_damper.yaml`` (noise on the velocity only).
An update through ``~/set_parameters_atomically`` (what ``ros2 param set`` calls)
must be accepted or refused with exactly the words the parameter-file reader
gives the same values, and the answers must be the engine's on the new model.
"""

import os

import pytest
from qeelgs_interfaces.srv import ComputeMinEnergy
from qeelgs_ros.engine import ModelError, Solver
from qeelgs_ros.params import load_model, load_parameter_file, model_from_parameters
from support.paths import CONFIG

pytestmark = pytest.mark.ros

NODE_CONFIG = os.path.join(CONFIG, 'mass_spring_damper.yaml')
#: A position actuator: it moves x1, where the velocity noise never acts directly.
POSITION_INPUT = {'system.B': [1.0, 0.0]}


def energy(client, **kwargs):
    response = client.call(ComputeMinEnergy, 'compute_min_energy',
                           ComputeMinEnergy.Request(**kwargs))
    assert response.success, response.message
    return response


def assert_serves(client, model):
    expected = Solver(model).min_energy(p1=0.9)
    response = energy(client, p1=0.9)
    for name in ('e_min', 'r2', 'p0', 'shift', 'e_min_zoh', 'e_min_discrete'):
        assert getattr(response, name) == getattr(expected, name), name


def test_singular_sigma_from_the_file_and_at_run_time(client):
    params = load_parameter_file(NODE_CONFIG)
    assert_serves(client, load_model(NODE_CONFIG))
    # The same values refused offline and by the node, in the same words.
    with pytest.raises(ModelError) as offline:
        model_from_parameters({**params, **POSITION_INPUT})
    assert offline.value.field == 'system.Sigma' and 'system.R' in offline.value.reason
    result = client.set_parameters_atomically(POSITION_INPUT)
    assert not result.successful and result.reason == str(offline.value)
    assert client.get_parameters(['system.B'])['system.B'][1] == [0.0, 0.5]
    assert_serves(client, load_model(NODE_CONFIG))
    # With an explicit effort weight, as a whole: accepted, and served as the engine answers.
    with_r = {**POSITION_INPUT, 'system.R': [2.0]}
    result = client.set_parameters_atomically(with_r)
    assert result.successful, result.reason
    assert_serves(client, model_from_parameters({**params, **with_r}))
    # Back to the file's model: R removed and B restored together.
    result = client.set_parameters_atomically({'system.B': [0.0, 0.5], 'system.R': []})
    assert result.successful, result.reason
    assert_serves(client, load_model(NODE_CONFIG))
