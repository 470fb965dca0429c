"""The execution parameters checked as a whole, the command limits and the clipped shift."""

import math

import numpy as np
import pytest

from qeelgs_ros.engine import ModelError
from qeelgs_ros.node.execution_settings import clip_commands, execution_settings, terminal_shift
from qeelgs_ros.params.table import EXECUTION_PARAMETERS


def defaults(**changes):
    """Return the execution parameters' defaults with ``changes``."""
    values = {spec.name: spec.default for spec in EXECUTION_PARAMETERS}
    values.update(changes)
    return values


def refusal(values, input_dim=1):
    with pytest.raises(ModelError) as error:
        execution_settings(values, input_dim)
    return str(error.value)


def test_state_timeout_defaults_to_two_steps():
    values = defaults()
    assert values['state_timeout'] == 0.0
    assert execution_settings(values, 1).estimate_timeout(0.25) == 0.5
    values['state_timeout'] = 0.1
    assert execution_settings(values, 1).estimate_timeout(0.25) == 0.1
    values['state_timeout'] = -1.0
    assert refusal(values).startswith('state_timeout: must be a number in [0, 3600]')


def test_late_tolerance_defaults_to_half_a_step():
    assert execution_settings(defaults(), 1).tolerance(0.01) == 0.005
    assert execution_settings(defaults(late_tolerance=0.002), 1).tolerance(0.01) == 0.002
    for bad in (-0.001, 3601.0, math.nan, True, 'half'):
        assert refusal(defaults(late_tolerance=bad)).startswith('late_tolerance: must be a number')


def test_choices_are_checked_by_name():
    assert refusal(defaults(final_command='brake')) == (
        "final_command: must be one of zero, hold, none, got 'brake'")
    assert refusal(defaults(trajectory_field='torque')).startswith(
        'trajectory_field: must be one of effort, velocities, accelerations, positions')


def test_limits_and_joints_need_one_entry_per_input():
    settings = execution_settings(defaults(max_command=[1, 2.5], joints='a, b'), 2)
    assert settings.max_command.tolist() == [1.0, 2.5] and settings.joints == ('a', 'b')
    assert execution_settings(defaults(), 2).max_command is None
    assert refusal(defaults(max_command=[1.0]), 2) == (
        'max_command: expected 2 numbers (one per input), got 1')
    assert refusal(defaults(max_command=[1.0, 0.0]), 2) == (
        'max_command: must be finite and > 0, got [1.0, 0.0]')
    assert refusal(defaults(joints=['a']), 2) == 'joints: expected 2 names (one per input), got 1'
    assert refusal(defaults(joints=['a', 'a']), 2) == (
        "joints: names must be distinct, got ['a', 'a']")
    assert refusal(defaults(joints=['a', ' ']), 2) == 'joints: joint names must not be empty'


def test_clipping_counts_the_rows_it_changes():
    u = np.array([[0.5, -3.0], [0.1, 0.2], [-2.0, 0.0]])
    same, rows = clip_commands(u, None)
    assert same is u and rows == 0
    same, rows = clip_commands(u, np.array([5.0, 5.0]))
    assert same is u and rows == 0
    clipped, rows = clip_commands(u, np.array([1.0, 1.0]))
    assert rows == 2
    assert clipped.tolist() == [[0.5, -1.0], [0.1, 0.2], [-1.0, 0.0]]


def test_terminal_shift_is_the_recursion_of_the_chain():
    rng = np.random.default_rng(7)
    A_d = np.eye(3) + 0.1 * rng.standard_normal((3, 3))
    B_d = rng.standard_normal((3, 2))
    u = rng.standard_normal((25, 2))
    w = np.array([1.0, -0.5, 2.0])
    x = np.zeros(3)
    for row in u:  # x_{k+1} = A_d x_k + B_d u_k, step by step
        x = A_d @ x + B_d @ row
    assert terminal_shift(A_d, B_d, u, w) == pytest.approx(float(w @ x), rel=1e-12, abs=1e-14)
