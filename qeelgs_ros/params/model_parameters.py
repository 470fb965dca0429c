"""
Flat parameter maps <-> :class:`~qeelgs_ros.engine.Model`, and the plan step limit.

The command line and the node build their model with
:func:`model_from_parameters` and check a plan's size with
:func:`check_plan_steps`, so both refuse the same files and the same plans
with the same words.
"""

from typing import Any, Dict, Mapping

from .table import MAX_PLAN_STEPS, MODEL_PARAMETERS
from ..engine.model import (Model, ModelError, request_horizon, request_sample_time,
                            steps_for)

__all__ = ['check_plan_steps', 'model_from_parameters', 'parameters_from_model',
           'plan_step_limit']


#: What a parameter of each kind holds, for messages.
_KIND_WORDS = {'int': 'integer', 'double': 'number', 'double_array': 'list of numbers',
               'string': 'string', 'bool': 'boolean'}


def _absent(value):
    return value is None or (isinstance(value, (list, tuple)) and len(value) == 0)


def model_from_parameters(params: Mapping[str, Any]) -> Model:
    """
    Build and validate a :class:`Model` from flat parameters (see :data:`MODEL_PARAMETERS`).

    Unknown names are ignored (they belong to the node); empty arrays and a zero
    ``sample_time`` or ``system.state_dim`` mean "not given".

    Raises
    ------
    ModelError
        ``<name>: is required`` for a missing required parameter, ``<name>:
        expected a ..., got a mapping`` for nested keys under a value's name,
        or the engine's reason for an invalid one.

    """
    for spec in MODEL_PARAMETERS:
        nested = sorted(key for key in params if str(key).startswith(spec.name + '.'))
        if nested and spec.name not in params:  # a mapping where a value belongs
            raise ModelError(spec.name, f'expected a {_KIND_WORDS[spec.kind]}, got a mapping '
                                        f'({nested[0]})')
        if spec.required and _absent(params.get(spec.name)):
            raise ModelError(spec.name, 'is required')
    state_dim = params.get('system.state_dim') or None
    A = params['system.A']
    nested = isinstance(A, (list, tuple)) and A and isinstance(A[0], (list, tuple))
    if state_dim is None and nested:
        state_dim = len(A)
    sample_time = params.get('sample_time')
    return Model.create(
        A=A, B=params['system.B'], Sigma=params['system.Sigma'],
        R=None if _absent(params.get('system.R')) else params['system.R'],
        horizon=params['horizon'], w=params['event.w'],
        threshold=params.get('event.threshold', 0.0),
        x0=None if _absent(params.get('initial_state.x0')) else params['initial_state.x0'],
        P0=None if _absent(params.get('initial_state.P0')) else params['initial_state.P0'],
        sample_time=None if sample_time in (None, 0, 0.0) else sample_time,
        state_dim=state_dim)


def parameters_from_model(model: Model) -> Dict[str, Any]:
    """Return the flat parameters that rebuild ``model`` (see :func:`model_from_parameters`)."""
    def flat(matrix):
        return [] if matrix is None else [float(x) for x in matrix.ravel()]
    return {
        'system.state_dim': model.state_dim,
        'system.A': flat(model.A),
        'system.B': flat(model.B),
        'system.Sigma': flat(model.Sigma),
        'system.R': flat(model.R),
        'event.w': flat(model.w),
        'event.threshold': float(model.threshold),
        'initial_state.x0': flat(model.x0),
        'initial_state.P0': flat(model.P0),
        'horizon': float(model.horizon),
        'sample_time': 0.0 if model.sample_time is None else float(model.sample_time),
    }


def plan_step_limit(params: Mapping[str, Any]) -> int:
    """Return ``max_plan_steps`` of flat parameters (its default when absent)."""
    limit = params.get('max_plan_steps', MAX_PLAN_STEPS)
    if isinstance(limit, bool) or not isinstance(limit, int) or limit < 1:
        raise ModelError('max_plan_steps', f'expected a positive integer, got {limit!r}')
    return limit


def check_plan_steps(model, horizon, sample_time, limit):
    """
    Refuse a plan of more than ``limit`` ZOH steps before it is computed.

    ``horizon`` and ``sample_time`` are the request's (None: the model's).  A
    request the engine would refuse anyway passes here: the engine explains it.

    Raises
    ------
    ModelError
        ``sample_time: the plan would have N steps, more than max_plan_steps = L``.

    """
    try:
        steps = steps_for(request_horizon(model, horizon), request_sample_time(model, sample_time))
    except (ModelError, TypeError, ZeroDivisionError):
        return
    if steps > limit:
        raise ModelError('sample_time', f'the plan would have {steps} steps, more than '
                                        f'max_plan_steps = {limit}')
