"""
Requests, engine results and messages: the one module that knows both sides.

Three directions:

* request -> engine keyword arguments: a field left at its default (0 or
  empty) becomes ``None``, "use the configured value" (for p0 and q0:
  "compute it from the model"); everything else goes to the engine as given,
  so the engine's validation words reach the caller unchanged;
* engine result -> response or message (:func:`fill`, :func:`trajectory_msg`);
* response -> the record printed by ``qeelgs query``, with the keys and the
  values of the offline command's JSON (:func:`record_from_response`).

The mapping of result fields to message fields is by name: a field the
message type does not have is skipped, one the result does not have keeps
its default.  An engine value of None (no sample time configured) becomes NaN
in a ``float64`` field and 0 in an integer one.  The closed-loop figures of
ComputeMinEnergy (:data:`FEEDBACK_FIELDS`) come from a second result, the
solver's ``FeedbackResult``, and are NaN when the request did not ask for them.
"""

import array
from dataclasses import fields as dataclass_fields
import math

import numpy as np

from ..engine import ModelError
from ..engine.feedback_tradeoff import TradeoffResult
from ..engine.records import SAMPLED_KEYS, tidy_record  # noqa: F401 - SAMPLED_KEYS re-exported
from ..engine.results import (EnergyResult, FEEDBACK_ABSENT, PlanResult, ProbabilityResult,
                              SnrResult)

#: Result record type of each ``qeelgs`` subcommand.
RESULT_TYPES = {
    'energy': EnergyResult,
    'snr': SnrResult,
    'probability': ProbabilityResult,
    'plan': PlanResult,
    'tradeoff': TradeoffResult,
}
#: Plan modes with their engine names; an empty ``mode`` means 'zoh'.
DEFAULT_MODE = 'zoh'
#: ExecutePlan's closed-loop modes and the metric of their policy.
FEEDBACK_MODES = {'feedback': 'zoh', 'feedback_discrete': 'discrete'}
#: The closed-loop figures of ComputeMinEnergy, copied from the solver's FeedbackResult.
FEEDBACK_FIELDS = ('e_min_feedback', 'e_min_feedback_error', 'e_min_feedback_zoh',
                   'e_min_feedback_zoh_grid_error', 'e_min_feedback_discrete',
                   'e_min_feedback_discrete_grid_error', 'kl_floor', 'kappa_min', 'kappa_max',
                   'feedback_ratio')
#: Those of them that need a sample time (left out of a record when absent, as offline).
FEEDBACK_SAMPLED_FIELDS = FEEDBACK_FIELDS[2:6]
#: Largest number of points of one ComputeTradeoff request.
MAX_TRADEOFF_POINTS = 100_000
#: Message text of a successful answer.
OK = 'ok'

_FLOAT_TYPES = ('double', 'float')
_INT_TYPES = ('int8', 'uint8', 'int16', 'uint16', 'int32', 'uint32', 'int64', 'uint64')


# -- request -> engine ------------------------------------------------------------------

def given(value):
    """
    Return a request number for the engine: 0 means "not given" (None).

    Anything else, NaN and infinities included, is passed on as a float so that
    the engine refuses it with its own message.
    """
    value = float(value)
    return None if value == 0.0 else value


def given_vector(values, state_dim, field='w'):
    """
    Return a request vector for the engine: empty means "not given" (None).

    The length is checked first, before any conversion, so an oversized array
    costs nothing; the message is the engine's (``w: expected 2 numbers, got 3``).
    """
    if len(values) == 0:
        return None
    if len(values) != state_dim:
        raise ModelError(field, f'expected {state_dim} numbers, got {len(values)}')
    return np.asarray(values, dtype=float)


def given_array(values, field, limit=MAX_TRADEOFF_POINTS):
    """Return a request array for the engine: empty means "not given" (None); at most ``limit``."""
    if len(values) == 0:
        return None
    if len(values) > limit:
        raise ModelError(field, f'at most {limit} numbers, got {len(values)}')
    return np.asarray(values, dtype=float)


def energy_kwargs(request, state_dim):
    """Keyword arguments of :meth:`Solver.min_energy` from a ComputeMinEnergy request."""
    return {'p1': given(request.p1), 'q1': given(request.q1), 'p0': given(request.p0),
            'q0': given(request.q0), 'w': given_vector(request.w, state_dim),
            'horizon': given(request.horizon)}


def snr_kwargs(request, state_dim):
    """Keyword arguments of :meth:`Solver.snr` from a ComputeSnr request."""
    return {'w': given_vector(request.w, state_dim), 'horizon': given(request.horizon)}


def probability_kwargs(request, state_dim):
    """
    Keyword arguments of :meth:`Solver.probability_at_energy` from a ComputeProbability request.

    The model has no configured energy budget, so ``energy`` is passed as given
    (0 is a zero budget: p1_max = p1_min = p0).
    """
    return {'energy': float(request.energy), 'p0': given(request.p0), 'q0': given(request.q0),
            'w': given_vector(request.w, state_dim), 'horizon': given(request.horizon)}


def plan_kwargs(request, state_dim):
    """Keyword arguments of :meth:`Solver.plan` from a PlanTrajectory request or a goal."""
    return {'p1': given(request.p1), 'q1': given(request.q1), 'p0': given(request.p0),
            'q0': given(request.q0), 'w': given_vector(request.w, state_dim),
            'horizon': given(request.horizon), 'sample_time': given(request.sample_time),
            'mode': request.mode or DEFAULT_MODE}


def feedback_kwargs(goal, state_dim):
    """
    Keyword arguments of :meth:`Solver.feedback` from an ExecutePlan goal in a feedback mode.

    ``feedback`` and ``feedback_discrete`` ask for the policy of the ``zoh`` and
    the ``discrete`` metric.
    """
    kwargs = plan_kwargs(goal, state_dim)
    kwargs['mode'] = FEEDBACK_MODES[kwargs['mode']]
    return kwargs


def tradeoff_kwargs(request, state_dim):
    """Keyword arguments of :meth:`Solver.tradeoff` from a ComputeTradeoff request."""
    return {'p1': given_array(request.p1, 'p1'), 'q1': given_array(request.q1, 'q1'),
            'energy': given_array(request.energy, 'energy'), 'p0': given(request.p0),
            'q0': given(request.q0), 'w': given_vector(request.w, state_dim),
            'horizon': given(request.horizon)}


def probability_request_kwargs(request):
    """Return the ``p1``, ``q1``, ``p0``, ``q0`` keywords of a request or goal (0: not given)."""
    return {'p1': given(request.p1), 'q1': given(request.q1), 'p0': given(request.p0),
            'q0': given(request.q0)}


# -- engine -> messages -----------------------------------------------------------------

def _double_array(values):
    flat = np.ascontiguousarray(values, dtype=float).ravel()
    out = array.array('d')
    out.frombytes(flat.tobytes())
    return out


def _converted(kind, value):
    if kind in _FLOAT_TYPES:
        return math.nan if value is None else float(value)
    if kind in _INT_TYPES:
        return 0 if value is None else int(value)
    if kind == 'boolean':
        return bool(value)
    if kind == 'string':
        return '' if value is None else str(value)
    if kind.startswith('sequence<double') or kind.startswith('double['):
        return _double_array([] if value is None else value)
    if kind.startswith('sequence<string'):
        return [str(item) for item in (value or ())]
    if kind.startswith('sequence<boolean'):
        return [bool(item) for item in (value or ())]
    raise TypeError(f'cannot convert a result value to the message type {kind}')


def fill(msg, result, skip=(), absent=None):
    """
    Copy every field of ``result`` that ``msg`` also has into ``msg``; return ``msg``.

    Parameters
    ----------
    msg : ROS message
        A response or message instance (fields are looked up by name).
    result : engine result record
        An :class:`EnergyResult`, :class:`SnrResult`, ... (any object with attributes).
    skip : iterable of str
        Field names to leave alone.
    absent : float, optional
        Value of the ``float64`` fields that ``result`` does not have (None:
        they keep their value).

    Returns
    -------
    msg

    """
    for name, kind in _fields(type(msg)):
        if name in skip:
            continue
        if not hasattr(result, name):
            if absent is not None and kind in _FLOAT_TYPES:
                setattr(msg, name, absent)
            continue
        setattr(msg, name, _converted(kind, getattr(result, name)))
    return msg


_FIELDS = {}


def _fields(msg_type):
    """Return the ``(name, type)`` pairs of a message type (computed once per type)."""
    fields = _FIELDS.get(msg_type)
    if fields is None:
        fields = tuple(msg_type.get_fields_and_field_types().items())
        _FIELDS[msg_type] = fields
    return fields


def success(response, result, message=OK):
    """
    Fill a service response from an engine result and mark it successful.

    A number the result does not have is NaN (the closed-loop figures of an
    energy answer without them).
    """
    fill(response, result, skip=('success', 'message'), absent=math.nan)
    response.success = True
    response.message = getattr(result, 'reason', '') or message
    return response


def fill_feedback(response, result):
    """Copy the closed-loop figures (:data:`FEEDBACK_FIELDS`) of a FeedbackResult; return it."""
    for name in FEEDBACK_FIELDS:
        value = getattr(result, name)
        setattr(response, name, math.nan if value is None else float(value))
    return response


def failure(response_type, message):
    """Return a fresh ``response_type`` with ``success: false`` and ``message``."""
    response = response_type()
    response.success = False
    response.message = message
    return response


def trajectory_msg(plan, stamp=None, frame_id=''):
    """
    Return the ControlTrajectory message of a :class:`PlanResult` (``u`` row-major).

    Parameters
    ----------
    plan : PlanResult
        The engine's plan.
    stamp : builtin_interfaces.msg.Time, optional
        Header stamp (the planning time).
    frame_id : str
        Header frame.

    Returns
    -------
    qeelgs_interfaces.msg.ControlTrajectory

    """
    from qeelgs_interfaces.msg import ControlTrajectory
    msg = ControlTrajectory()
    if stamp is not None:
        msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    fill(msg, plan, skip=('header', 'u'))
    msg.u = _double_array(plan.u)
    return msg


def command_msg(row):
    """Return a ``std_msgs/Float64MultiArray`` holding one ZOH input row (dimension 'u')."""
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension
    msg = Float64MultiArray()
    msg.layout.dim.append(MultiArrayDimension(label='u', size=len(row), stride=len(row)))
    msg.data = _double_array(row)
    return msg


def joint_trajectory_msg(rows, joints, field, sample_time, stamp=None, final_row=None):
    """
    Return ZOH rows as a ``trajectory_msgs/JointTrajectory`` for joint_trajectory_controller.

    Parameters
    ----------
    rows : ndarray, shape (steps, m)
        The commands; row k becomes the point at ``time_from_start = k dt``.
    joints : sequence of str
        ``joint_names`` (m names).
    field : {'effort', 'velocities', 'accelerations', 'positions'}
        The point field that carries the command.
    sample_time : float
        dt [s].
    stamp : builtin_interfaces.msg.Time, optional
        ``header.stamp``: the planned start; zero (the default) means "now" to the controller.
    final_row : ndarray, shape (m,), optional
        One more point at ``time_from_start = steps dt`` (the final command).

    Returns
    -------
    trajectory_msgs.msg.JointTrajectory

    """
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
    msg = JointTrajectory()
    if stamp is not None:
        msg.header.stamp = stamp
    msg.joint_names = [str(name) for name in joints]
    rows = np.asarray(rows, dtype=float).reshape(-1, len(msg.joint_names))
    if final_row is not None:
        rows = np.vstack([rows, np.asarray(final_row, dtype=float).reshape(1, -1)])
    points = []
    for k, row in enumerate(rows):
        point = JointTrajectoryPoint()
        setattr(point, field, _double_array(row))
        nanoseconds = int(round(k * sample_time * 1e9))
        point.time_from_start.sec, point.time_from_start.nanosec = divmod(nanoseconds, 10 ** 9)
        points.append(point)
    msg.points = points
    return msg


def trajectory_rows(msg):
    """Return the ``steps x input_dim`` input of a ControlTrajectory as a numpy array."""
    u = np.asarray(msg.u, dtype=float)
    if msg.input_dim == 0:
        return u.reshape(msg.steps, 0)
    return u.reshape(-1, msg.input_dim)


# -- response -> offline record ---------------------------------------------------------

def _plain(value):
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, (array.array, list, tuple, np.ndarray)):
        return [_plain(float(x)) for x in value]
    return value


def missing_keys(kind):
    """Keys of the offline record that the ROS interface of ``kind`` does not carry."""
    source = _source_type(kind)
    derived = _DERIVED.get(kind, ())
    available = source.get_fields_and_field_types()
    return tuple(f.name for f in dataclass_fields(RESULT_TYPES[kind])
                 if f.name not in available and f.name not in derived)


def _source_type(kind):
    from qeelgs_interfaces.msg import ControlTrajectory
    from qeelgs_interfaces.srv import (ComputeMinEnergy, ComputeProbability, ComputeSnr,
                                       ComputeTradeoff)
    return {'energy': ComputeMinEnergy.Response, 'snr': ComputeSnr.Response,
            'probability': ComputeProbability.Response, 'plan': ControlTrajectory,
            'tradeoff': ComputeTradeoff.Response}[kind]


#: Record keys derived exactly from other response fields or from the request.
_DERIVED = {
    'energy': ('steps', 'reason'),
    'snr': ('reason',),
    'probability': ('energy',),
    'plan': (),
    'tradeoff': (),
}


def record_from_response(kind, response, energy=None):
    """
    Return the offline command's record (same keys, order and values) for a response.

    Parameters
    ----------
    kind : {'energy', 'snr', 'probability', 'plan', 'tradeoff'}
        The offline subcommand whose record is wanted.
    response : service response
        A successful ComputeMinEnergy, ComputeSnr, ComputeProbability,
        PlanTrajectory or ComputeTradeoff response.
    energy : float, optional
        The request's energy budget (``probability``; the response does not echo it).

    Returns
    -------
    dict
        Non-finite numbers are None, sampled-data keys without a value and an
        empty ``reason`` are left out, exactly as offline.  Keys the interface
        does not carry (see :func:`missing_keys`) are absent.  An energy answer
        with closed-loop figures (``feedback: true``) has the keys of
        :data:`FEEDBACK_FIELDS` last (the sampled ones only when present); a
        trade-off's arrays that the request did not ask for are None, as in
        ``TradeoffResult.to_dict()``.

    """
    source = response.trajectory if kind == 'plan' else response
    available = source.get_fields_and_field_types()
    record = {}
    for name in RESULT_TYPES[kind].keys():
        if name in available:
            record[name] = _plain(getattr(source, name))
        elif name == 'steps' and 'sample_time' in record:
            sample_time = record['sample_time']
            # The engine's steps_for(): N = round(T / dt).
            record[name] = (None if sample_time is None
                            else int(round(record['horizon'] / sample_time)))
        elif name == 'reason':
            ok = record.get('feasible', record.get('reachable', True))
            record[name] = '' if ok else response.message
        elif name == 'energy' and kind == 'probability' and energy is not None:
            record[name] = float(energy)
    if kind == 'energy' and response.message.startswith(FEEDBACK_ABSENT):
        record['feedback_reason'] = response.message
    if kind == 'energy' and not math.isnan(response.e_min_feedback):
        for name in FEEDBACK_FIELDS:
            value = _plain(getattr(response, name))
            if value is not None or name not in FEEDBACK_SAMPLED_FIELDS:
                record[name] = value
    if kind == 'tradeoff':
        return {name: value if value != [] else None for name, value in record.items()}
    if kind == 'plan':
        rows = trajectory_rows(source)
        record['u'] = [[_plain(float(x)) for x in row] for row in rows]
        record['steps'] = int(source.steps)
        record['input_dim'] = int(source.input_dim)
    return tidy_record(record)
