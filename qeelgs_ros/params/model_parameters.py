"""
Flat parameter maps <-> :class:`~qeelgs_ros.engine.Model`, and the plan step limit.

The command line and the node build their model with
:func:`model_from_parameters` and check a plan's size with
:func:`check_plan_steps`, so both refuse the same files and the same plans
with the same words.
"""

from typing import Any, Dict, Mapping

from .table import MAX_PLAN_STEPS, MODEL_PARAMETERS, SEGMENT_PARAMETERS, segment_parameters
from ..engine.model import (Model, ModelError, request_horizon, request_sample_time,
                            steps_for)
from ..engine.schedule import check_segment_name, MAX_SEGMENTS, Schedule, Segment

__all__ = ['check_plan_steps', 'model_from_parameters', 'parameters_from_model',
           'plan_step_limit', 'segment_names']


#: What a parameter of each kind holds, for messages.
_KIND_WORDS = {'int': 'integer', 'double': 'number', 'double_array': 'list of numbers',
               'string': 'string', 'string_array': 'list of names', 'bool': 'boolean'}
#: The single-plant fields a schedule leaves to its segments.
_PLANT_FIELDS = ('system.A', 'system.B', 'system.Sigma', 'system.R')
_SEGMENT_FIELDS = tuple(spec.name.rsplit('.', 1)[1] for spec in SEGMENT_PARAMETERS)


def _absent(value):
    return value is None or (isinstance(value, (list, tuple)) and len(value) == 0)


def segment_names(params: Mapping[str, Any]):
    """
    Return the checked names of ``system.segments`` (an empty tuple for a constant plant).

    Raises
    ------
    ModelError
        ``system.segments: ...`` when it is not a list of distinct segment names.

    """
    names = params.get('system.segments')
    if _absent(names):
        return ()
    if isinstance(names, str) or not isinstance(names, (list, tuple)):
        raise ModelError('system.segments', f'expected a list of segment names, got '
                         f'{type(names).__name__} {names!r}')
    if len(names) > MAX_SEGMENTS:
        raise ModelError('system.segments', f'{len(names)} segments exceed the limit of '
                         f'{MAX_SEGMENTS}')
    for name in names:
        check_segment_name(name)
    duplicates = sorted({name for name in names if names.count(name) > 1})
    if duplicates:
        raise ModelError('system.segments', f'segment {duplicates[0]!r} appears twice')
    return tuple(names)


def _optional(params, name):
    value = params.get(name)
    return None if _absent(value) else value


def _schedule_of(params, names, state_dim):
    """Return the validated :class:`Schedule` of the segments ``names`` of flat parameters."""
    for name in _PLANT_FIELDS:
        if not _absent(params.get(name)):
            raise ModelError(name, 'must be empty with system.segments: each segment gives '
                             'its own (system.<segment>.' + name.split('.', 1)[1] + ')')
    listed = set(names)
    for key in params:
        parts = str(key).split('.')
        if len(parts) >= 3 and parts[0] == 'system' and parts[1] in listed and (
                len(parts) > 3 or parts[2] not in _SEGMENT_FIELDS):
            raise ModelError(str(key), f'not a segment field (system.{parts[1]}.'
                             f'{"|".join(_SEGMENT_FIELDS)})')
    segments = []
    for name in names:
        specs = segment_parameters(name)
        for spec in specs:
            if spec.required and _absent(params.get(spec.name)):
                raise ModelError(spec.name, 'is required')
        duration, A, B, Sigma, R = (params.get(spec.name) for spec in specs)
        segments.append(Segment.create(name, duration, A, B, Sigma,
                                       None if _absent(R) else R, state_dim=state_dim))
    return Schedule.create(segments)


def model_from_parameters(params: Mapping[str, Any]) -> Model:
    """
    Build and validate a :class:`Model` from flat parameters (see :data:`MODEL_PARAMETERS`).

    Unknown names are ignored (they belong to the node); empty arrays and a zero
    ``sample_time`` or ``system.state_dim`` mean "not given".  With
    ``system.segments``, the plant is the schedule of those segments, each from
    its ``system.<segment>.duration|A|B|Sigma|R`` (the fields of segments not
    listed are ignored); ``system.A`` ... are then empty and ``horizon`` is the
    sum of the durations (given, it must equal it).

    Raises
    ------
    ModelError
        ``<name>: is required`` for a missing required parameter, ``<name>:
        expected a ..., got a mapping`` for nested keys under a value's name,
        or the engine's reason for an invalid one.

    """
    names = segment_names(params)
    for spec in MODEL_PARAMETERS:
        nested = sorted(key for key in params if str(key).startswith(spec.name + '.'))
        if nested and spec.name not in params:  # a mapping where a value belongs
            raise ModelError(spec.name, f'expected a {_KIND_WORDS[spec.kind]}, got a mapping '
                                        f'({nested[0]})')
        given_by_segments = names and (spec.name in _PLANT_FIELDS or spec.name == 'horizon')
        if spec.required and not given_by_segments and _absent(params.get(spec.name)):
            raise ModelError(spec.name, 'is required')
    state_dim = params.get('system.state_dim') or None
    sample_time = params.get('sample_time')
    if names:
        horizon = params.get('horizon')
        return Model.from_schedule(
            _schedule_of(params, names, state_dim), w=params['event.w'],
            threshold=params.get('event.threshold', 0.0),
            x0=_optional(params, 'initial_state.x0'), P0=_optional(params, 'initial_state.P0'),
            sample_time=None if sample_time in (None, 0, 0.0) else sample_time,
            horizon=None if horizon in (None, 0, 0.0) else horizon)
    A = params['system.A']
    nested = isinstance(A, (list, tuple)) and A and isinstance(A[0], (list, tuple))
    if state_dim is None and nested:
        state_dim = len(A)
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
    """
    Return the flat parameters that rebuild ``model`` (see :func:`model_from_parameters`).

    A schedule's segments come as ``system.segments`` and their fields.
    """
    def flat(matrix):
        return [] if matrix is None else [float(x) for x in matrix.ravel()]
    plant = {'system.A': flat(model.A), 'system.B': flat(model.B),
             'system.Sigma': flat(model.Sigma), 'system.R': flat(model.R)}
    segments = {'system.segments': []}
    if model.segmented:
        plant = dict.fromkeys(plant, [])
        segments['system.segments'] = list(model.schedule.names)
        for segment in model.schedule.segments:
            segments[f'system.{segment.name}.duration'] = float(segment.duration)
            for part in ('A', 'B', 'Sigma', 'R'):
                segments[f'system.{segment.name}.{part}'] = flat(getattr(segment, part))
    return {
        'system.state_dim': model.state_dim,
        **segments,
        **plant,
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
