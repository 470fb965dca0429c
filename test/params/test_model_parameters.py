"""The plan step limit shared by the node and ``qeelgs plan``."""

import os

import pytest

from qeelgs_ros.cli.main import main
from qeelgs_ros.engine import ModelError
from qeelgs_ros.params.model_parameters import check_plan_steps, plan_step_limit
from qeelgs_ros.params.parameter_file import load_model
from qeelgs_ros.params.table import MAX_PLAN_STEPS

ODD_NUMBERS_FILE = os.path.join(os.path.dirname(__file__), 'odd_numbers.yaml')
#: What both the node and the command line say for a plan of 10^4 steps over a limit of 5000.
TOO_MANY = 'sample_time: the plan would have 10000 steps, more than max_plan_steps = 5000'


def test_the_limit_counts_steps_of_the_request_or_the_model():
    model = load_model(ODD_NUMBERS_FILE)  # T = 1, dt = 1e-3
    check_plan_steps(model, None, None, 1000)
    with pytest.raises(ModelError, match='would have 1000 steps, more than max_plan_steps = 999'):
        check_plan_steps(model, None, None, 999)
    with pytest.raises(ModelError) as raised:
        check_plan_steps(model, None, 1e-4, 5000)
    assert str(raised.value) == TOO_MANY
    with pytest.raises(ModelError, match='2000 steps'):
        check_plan_steps(model, 2.0, None, 1999)
    # A request the engine refuses anyway passes here: the engine explains it.
    check_plan_steps(model, None, 0.3, 1)


@pytest.mark.parametrize('params, limit', [({}, MAX_PLAN_STEPS), ({'max_plan_steps': 7}, 7)])
def test_the_limit_of_a_file(params, limit):
    assert plan_step_limit(params) == limit


@pytest.mark.parametrize('value', [0, -1, 2.5, True, 'many'])
def test_a_bad_limit_in_a_file_is_refused(value):
    with pytest.raises(ModelError, match='^max_plan_steps: expected a positive integer'):
        plan_step_limit({'max_plan_steps': value})


def test_qeelgs_plan_enforces_the_files_limit(capsys):
    assert main(['plan', '--params', ODD_NUMBERS_FILE, '--p1', '0.9', '--json']) == 0
    assert '"steps": 1000' in capsys.readouterr().out
    assert main(['plan', '--params', ODD_NUMBERS_FILE, '--p1', '0.9',
                 '--sample-time', '1e-4']) == 2
    assert capsys.readouterr().err == f'qeelgs plan: error: {TOO_MANY}\n'
