"""The parameter-file reader: YAML 1.2 numbers as rcl reads them, and the rcl-compatible copy."""

import os

import pytest
from qeelgs_ros.cli.main import main
from qeelgs_ros.engine import ModelError
from qeelgs_ros.params.parameter_file import (has_mixed_lists, load_model, load_parameter_file,
                                              rcl_compatible_copy, RclLoader, uniform_lists)
import yaml

#: Numbers as YAML 1.2 reads them, in lists mixing integers and doubles.
ODD_NUMBERS_FILE = os.path.join(os.path.dirname(__file__), 'odd_numbers.yaml')
with open(ODD_NUMBERS_FILE, encoding='utf-8') as _stream:
    ODD_NUMBERS = _stream.read()


@pytest.mark.parametrize('text, value', [
    ('1e-3', 1e-3), ('1E+2', 100.0), ('.5', 0.5), ('1.', 1.0), ('-0.', 0.0), ('+2.5e-1', 0.25),
    ('7', 7), ('-0', 0), ('0', 0), ('.inf', float('inf')), ('"1e-3"', '1e-3'), ('abc', 'abc'),
])
def test_numbers_follow_yaml_1_2(text, value):
    parsed = yaml.load(f'x: {text}', Loader=RclLoader)['x']
    assert parsed == value and type(parsed) is type(value)


def test_the_odd_number_file_is_read_as_written():
    path = ODD_NUMBERS_FILE
    flat = load_parameter_file(path)
    assert flat['sample_time'] == 1e-3 and isinstance(flat['sample_time'], float)
    assert flat['system.A'] == [0, 1.0, 0, 0] and flat['horizon'] == 1
    model = load_model(path)
    assert model.sample_time == 1e-3 and model.steps == 1000
    assert model.Sigma.tolist() == [[0.25, 0.0], [0.0, 0.25]]
    assert model.x0.tolist() == [0.5, 0.0]


def test_the_command_line_reads_1e_minus_3(capsys):
    assert main(['energy', '--params', ODD_NUMBERS_FILE, '--p1', '0.9', '--json']) == 0
    assert '"sample_time": 0.001' in capsys.readouterr().out


def test_a_file_without_horizon_is_refused(tmp_path, capsys):
    path = tmp_path / 'no_horizon.yaml'
    path.write_text(ODD_NUMBERS.replace('    horizon: 1\n', ''))
    with pytest.raises(ModelError, match='^horizon: is required$'):
        load_model(str(path))
    assert main(['energy', '--params', str(path), '--p1', '0.9']) == 2
    assert capsys.readouterr().err == 'qeelgs energy: error: horizon: is required\n'


def test_mixed_lists_become_doubles_in_the_copy(tmp_path):
    document = {'a': {'ros__parameters': {'x': [0.5, 0, 1], 'y': [1, 2], 'z': [True, 1]}}}
    assert has_mixed_lists(document)
    assert uniform_lists(document)['a']['ros__parameters'] == {
        'x': [0.5, 0.0, 1.0], 'y': [1, 2], 'z': [True, 1]}
    assert not has_mixed_lists(uniform_lists(document))
    path = tmp_path / 'mixed.yaml'
    path.write_text(yaml.safe_dump(document))
    copy = rcl_compatible_copy(str(path), str(tmp_path), 3)
    assert copy is not None and copy != str(path)
    assert load_parameter_file(copy, 'a')['x'] == [0.5, 0.0, 1.0]
    plain = tmp_path / 'plain.yaml'
    plain.write_text('a: {ros__parameters: {y: [1, 2]}}\n')
    assert rcl_compatible_copy(str(plain), str(tmp_path)) is None
    assert rcl_compatible_copy(str(tmp_path / 'missing.yaml'), str(tmp_path)) is None
