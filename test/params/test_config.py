"""Parameter files <-> Model: sections, flattening, integers, optional fields, errors."""

import math
import os

import numpy as np
import pytest

from qeelgs_ros.engine import ModelError, Solver
from qeelgs_ros.params import (load_model, load_parameter_file, model_from_parameters,
                               MODEL_PARAMETERS, parameters_from_model)
from support.paths import ROOT

DRONE = """
{root}:
  ros__parameters:
    system:
      state_dim: 2
      A: [0, 1, 0, 0]
      B: [0, 1]
      Sigma: [0.25, 0, 0, 0.25]
    event: {{w: [1, 0], threshold: 0}}
    horizon: 1
"""

CONFIG = os.path.join(ROOT, 'config', '')


def write(tmp_path, text, name='params.yaml'):
    path = tmp_path / name
    path.write_text(text)
    return str(path)


@pytest.mark.parametrize('root', ['qeelgs', '/qeelgs', '/**', '/robot1/qeelgs', 'robot1/qeelgs'])
def test_sections_and_integer_arrays_are_accepted(tmp_path, root):
    model = load_model(write(tmp_path, DRONE.format(root=root)))
    assert model.A.dtype == float and model.A.tolist() == [[0.0, 1.0], [0.0, 0.0]]
    assert model.horizon == 1.0 and model.sample_time is None and model.P0 is None
    assert model.x0.tolist() == [0.0, 0.0]
    # ERRATA 1: the drone example's ratio is exactly T^2 / (3 + T^2) = 1/4.
    assert math.isclose(Solver(model).snr().r2, 0.25, rel_tol=1e-14)


def test_specific_section_overrides_wildcard(tmp_path):
    text = DRONE.format(root='/**') + """
qeelgs:
  ros__parameters:
    horizon: 2.0
other_node:
  ros__parameters:
    horizon: 5.0
"""
    params = load_parameter_file(write(tmp_path, text))
    assert params['horizon'] == 2.0 and params['system.A'] == [0, 1, 0, 0]


def test_dotted_keys_equal_nested_keys(tmp_path):
    dotted = """
qeelgs:
  ros__parameters:
    system.A: [0.0, 1.0, 0.0, 0.0]
    system.B: [0.0, 1.0]
    system.Sigma: [0.25, 0.0, 0.0, 0.25]
    event.w: [1.0, 0.0]
    horizon: 1.0
"""
    a = load_model(write(tmp_path, dotted, 'a.yaml'))
    b = load_model(write(tmp_path, DRONE.format(root='qeelgs'), 'b.yaml'))
    assert a.same_plant(b) and np.array_equal(a.w, b.w)


def test_round_trip_through_parameters():
    model = load_model(CONFIG + 'planar_base.yaml')
    again = model_from_parameters(parameters_from_model(model))
    assert again.same_plant(model)
    for name in ('w', 'x0', 'P0'):
        assert np.array_equal(getattr(again, name), getattr(model, name))
    assert (again.threshold, again.horizon, again.sample_time) == (
        model.threshold, model.horizon, model.sample_time)
    assert set(parameters_from_model(model)) == {spec.name for spec in MODEL_PARAMETERS}


@pytest.mark.parametrize('name', ['drone_altitude', 'planar_base', 'manipulator_joint_r',
                                  'mass_spring_damper', 'vehicle_coast_brake'])
def test_shipped_configs_load(name):
    model = load_model(f'{CONFIG}{name}.yaml')
    result = Solver(model).min_energy(p1=0.95)
    assert result.feasible and math.isfinite(result.e_min) and result.e_min > 0
    assert model.sample_time is not None and result.e_min_zoh >= result.e_min * (1 - 1e-12)


def test_multi_input_example_has_several_inputs():
    assert load_model(CONFIG + 'planar_base.yaml').input_dim == 2
    model = load_model(CONFIG + 'manipulator_joint_r.yaml')
    assert model.input_dim == 3 and model.R is not None


@pytest.mark.parametrize('text, field', [
    ('qeelgs: [1, 2]', 'params'),
    ('not: [valid', 'params'),
    ('other:\n  ros__parameters: {horizon: 1.0}', 'params'),
    ('qeelgs:\n  horizon: 1.0', 'params'),
    ('qeelgs:\n  ros__parameters: {horizon: 1.0}', 'system.A'),
])
def test_bad_files_name_the_problem(tmp_path, text, field):
    with pytest.raises(ModelError) as error:
        load_model(write(tmp_path, text))
    assert error.value.field == field


def test_missing_file(tmp_path):
    with pytest.raises(ModelError, match='cannot read'):
        load_model(str(tmp_path / 'absent.yaml'))


def test_state_dim_mismatch_is_reported(tmp_path):
    text = DRONE.format(root='qeelgs').replace('state_dim: 2', 'state_dim: 3')
    with pytest.raises(ModelError) as error:
        load_model(write(tmp_path, text))
    assert error.value.field == 'system.A' and '9' in str(error.value)


def test_sample_time_must_divide_horizon(tmp_path):
    text = DRONE.format(root='qeelgs') + '    sample_time: 0.3\n'
    with pytest.raises(ModelError) as error:
        load_model(write(tmp_path, text))
    assert error.value.field == 'sample_time'
    assert '1.0' in str(error.value) and '0.3' in str(error.value)


def test_velocity_noise_file_has_a_singular_sigma_and_its_ratio_is_one():
    model = load_model(CONFIG + 'mass_spring_damper.yaml')
    assert np.linalg.matrix_rank(model.Sigma) == 1 and model.R is None
    # The force enters where the force noise does: B M^+ B^T = Sigma, so R_T^2 = 1.
    assert math.isclose(Solver(model).snr().r2, 1.0, rel_tol=1e-13)


SINGULAR = DRONE.replace('Sigma: [0.25, 0, 0, 0.25]', 'Sigma: [0, 0, 0, 0.25]')


def test_singular_sigma_in_a_file_needs_b_in_its_range_or_an_r(tmp_path):
    # B = e2 (velocity input), noise on the velocity: accepted as it is.
    assert load_model(write(tmp_path, SINGULAR.format(root='qeelgs'))).R is None
    position = SINGULAR.format(root='qeelgs').replace('B: [0, 1]', 'B: [1, 0]')
    with pytest.raises(ModelError) as error:
        load_model(write(tmp_path, position))
    assert str(error.value).startswith('system.Sigma: is only positive semidefinite')
    assert 'system.R' in error.value.reason
    with_r = position.replace('B: [1, 0]', 'B: [1, 0]\n      R: [2.0]')
    assert load_model(write(tmp_path, with_r)).R.tolist() == [[2.0]]
