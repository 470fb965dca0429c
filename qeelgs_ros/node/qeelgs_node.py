"""
The ``qeelgs`` ROS 2 node: the engine behind services, topics and actions.

Every answer comes from one :class:`qeelgs_ros.engine.Solver`, the same object
type the offline command line uses, so offline and online numbers agree bit
for bit.  The solver is immutable and is replaced as a whole (one reference
assignment) when the parameters or the state estimate change; a callback
reads ``self._solver`` once and uses that object throughout, so no answer
ever mixes two models.

Interfaces (``~`` is the node's name, ``/qeelgs`` by default)::

    services   ~/compute_min_energy  ~/compute_snr  ~/compute_probability  ~/plan_trajectory
    actions    ~/execute_plan  ~/validate
    publishes  ~/control_trajectory (reliable, transient local, depth 1)
               ~/control_command (std_msgs/Float64MultiArray, one per ZOH step)
               /diagnostics (diagnostic_msgs/DiagnosticArray)
    subscribes ~/state (qeelgs_interfaces/StateEstimate; best effort, depth 1)

The three scalar queries are served by a hidden helper node
(``_<name>_queries``, same namespace, service names under this node's name)
spun by a SingleThreadedExecutor of its own; everything else runs on the
node's MultiThreadedExecutor.  See ``docs/node.md`` for the parameters, QoS,
callback groups, the preemption policy and the semantics of run-time
parameter updates.
"""

from dataclasses import dataclass
import math
import os
import re
import sys
import tempfile
import threading
import time
from typing import Any, Optional

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
import numpy as np
from qeelgs_interfaces.action import ExecutePlan, Validate
from qeelgs_interfaces.msg import ControlTrajectory, StateEstimate
from qeelgs_interfaces.srv import ComputeMinEnergy, ComputeProbability, ComputeSnr, PlanTrajectory
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
import rclpy
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.duration import Duration
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64MultiArray
import yaml

from . import conversions
from ..engine import ModelError, solver_for
from ..engine.model import (MAX_STATE_DIM, MAX_STEPS, request_horizon, request_sample_time,
                            steps_for)
from ..engine.threads import use_single_blas_thread
from ..params.config import model_from_parameters, MODEL_PARAMETERS

#: Defaults of the Validate action (qeelgs_ros.validation.checks, imported on first use:
#: it needs scipy.stats, which takes a while to import).
DEFAULT_PATHS = 200_000
MAX_PATHS = 10 ** 10

#: Default node name.
NODE_NAME = 'qeelgs'
#: Worker threads of the node's MultiThreadedExecutor: one running plan, one
#: validation, and the rest for plan requests, parameter services and the state
#: topic.  The scalar queries have their own SingleThreadedExecutor.
EXECUTOR_THREADS = 5
#: Polling period [s] of the command stream while simulated time is active.
SIM_TIME_POLL = 0.002
#: Longest wait [s] for the action server to mark a goal as canceling.
CANCEL_SETTLE_TIMEOUT = 1.0
#: Shortest interval [s] between two Validate feedback messages (the last one always goes).
VALIDATE_FEEDBACK_PERIOD = 0.05
#: Services keep this many waiting requests: the default depth of 10 drops a burst from
#: several clients.
SERVICE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                         reliability=ReliabilityPolicy.RELIABLE)
#: Status name of the node on /diagnostics.
DIAGNOSTIC_NAME = 'qeelgs: model'

#: The model parameters that belong to the initial state (see :meth:`QeelgsNode._on_state`).
INITIAL_STATE_PARAMETERS = ('initial_state.x0', 'initial_state.P0')


@dataclass(frozen=True)
class NodeParameter:
    """A node-level (not model) parameter: statically typed, with an optional range."""

    name: str
    default: Any
    description: str
    read_only: bool = False
    integer_range: Optional[IntegerRange] = None
    floating_point_range: Optional[FloatingPointRange] = None


NODE_PARAMETERS = (
    NodeParameter('max_plan_steps', 1_000_000,
                  'Largest number of ZOH steps PlanTrajectory and ExecutePlan accept.',
                  integer_range=IntegerRange(from_value=1, to_value=MAX_STEPS, step=1)),
    NodeParameter('diagnostics_period', 1.0, 'Period of the /diagnostics status [s].',
                  read_only=True,
                  floating_point_range=FloatingPointRange(from_value=0.01, to_value=3600.0)),
    NodeParameter('frame_id', '', 'header.frame_id of the published ControlTrajectory messages.'),
    NodeParameter('execute_publish_trajectory', True,
                  'ExecutePlan also publishes its plan on ~/control_trajectory.'),
    NodeParameter('validate_paths', DEFAULT_PATHS,
                  'Simulated paths per simulation of a Validate goal that gives paths = 0.',
                  integer_range=IntegerRange(from_value=1, to_value=MAX_PATHS, step=1)),
    NodeParameter('validate_seed', 0, 'Random seed of a Validate goal that gives seed = 0.',
                  integer_range=IntegerRange(from_value=0, to_value=2 ** 32 - 1, step=1)),
)

_MODEL_SPECS = {spec.name: spec for spec in MODEL_PARAMETERS}
_NODE_SPECS = {spec.name: spec for spec in NODE_PARAMETERS}
_WANTED = {'int': 'an integer', 'double': 'a number', 'double_array': 'a list of numbers'}
_CONSTRAINTS = {
    'int': 'integer; 0 infers n from system.A',
    'double': 'integer or double',
    'double_array': 'list of integers or of doubles, flat row-major; [] means not given',
}
_TYPE_WORDS = {
    Parameter.Type.NOT_SET: 'no value',
    Parameter.Type.BOOL: 'a boolean',
    Parameter.Type.INTEGER: 'an integer',
    Parameter.Type.DOUBLE: 'a double',
    Parameter.Type.STRING: 'a string',
    Parameter.Type.BYTE_ARRAY: 'a byte array',
    Parameter.Type.BOOL_ARRAY: 'a list of booleans',
    Parameter.Type.INTEGER_ARRAY: 'a list of integers',
    Parameter.Type.DOUBLE_ARRAY: 'a list of doubles',
    Parameter.Type.STRING_ARRAY: 'a list of strings',
}


def _short(value, limit=60):
    text = repr(value)
    return text if len(text) <= limit else text[:limit - 3] + '...'


def model_value(spec, parameter):
    """
    Return the plain value of a model parameter, or raise :class:`ModelError`.

    Integers are accepted where doubles are expected (``A: [0, 1, 0, 0]``);
    anything else of the wrong type (strings, booleans, ...) is refused with the
    parameter's name and the type that was given.
    """
    kind, type_, value = spec.kind, parameter.type_, parameter.value
    if kind == 'int' and type_ == Parameter.Type.INTEGER:
        return int(value)
    if kind == 'double' and type_ in (Parameter.Type.INTEGER, Parameter.Type.DOUBLE):
        return float(value)
    if kind == 'double_array':
        if type_ in (Parameter.Type.INTEGER_ARRAY, Parameter.Type.DOUBLE_ARRAY):
            return np.asarray(value, dtype=float).tolist()
        if type_ == Parameter.Type.BYTE_ARRAY and len(value) == 0:
            return []
    if type_ == Parameter.Type.NOT_SET:
        raise ModelError(spec.name,
                         f'cannot be unset; give {_short(spec.default)} for the default')
    raise ModelError(spec.name, f'expected {_WANTED[spec.kind]}, got {_TYPE_WORDS[type_]} '
                                f'{_short(value)}')


def _normalized(spec, parameter):
    """Return the parameter with integers turned into doubles where doubles are expected."""
    type_ = parameter.type_
    if spec.kind == 'double' and type_ == Parameter.Type.INTEGER:
        return Parameter(parameter.name, Parameter.Type.DOUBLE, float(parameter.value))
    if spec.kind == 'double_array' and (
            type_ == Parameter.Type.INTEGER_ARRAY or type_ == Parameter.Type.NOT_SET
            or (type_ == Parameter.Type.BYTE_ARRAY and len(parameter.value) == 0)):
        values = [] if parameter.value is None else np.asarray(parameter.value, float).tolist()
        return Parameter(parameter.name, Parameter.Type.DOUBLE_ARRAY, values)
    return parameter


def _model_descriptor(spec):
    descriptor = ParameterDescriptor(
        description=spec.description + (' Required.' if spec.required else ''),
        additional_constraints=_CONSTRAINTS[spec.kind], dynamic_typing=True)
    if spec.kind == 'int':
        descriptor.integer_range = [IntegerRange(from_value=0, to_value=MAX_STATE_DIM, step=1)]
    return descriptor


def _node_descriptor(spec):
    descriptor = ParameterDescriptor(description=spec.description, read_only=spec.read_only)
    if spec.integer_range is not None:
        descriptor.integer_range = [spec.integer_range]
    if spec.floating_point_range is not None:
        descriptor.floating_point_range = [spec.floating_point_range]
    return descriptor


def parameters_markdown():
    """Return the node's parameters as a Markdown table (model parameters first)."""
    rows = ['| name | type | default | description |', '|---|---|---|---|']
    for spec in MODEL_PARAMETERS:
        text = spec.description + (' **Required.**' if spec.required else '')
        rows.append(f'| `{spec.name}` | {spec.kind} | `{spec.default!r}` | {text} |')
    for spec in NODE_PARAMETERS:
        kind = {bool: 'bool', int: 'int', float: 'double', str: 'string'}[type(spec.default)]
        text = spec.description + (' Read-only.' if spec.read_only else '')
        rows.append(f'| `{spec.name}` | {kind} | `{spec.default!r}` | {text} |')
    return '\n'.join(rows) + '\n'


def _declare_error(name, error):
    """Return the reason of an rclpy declaration error, without rclpy's wrapping."""
    text = str(error.args[0]) if error.args else str(error)
    text = text.split('Reason: ', 1)[-1]
    if text.endswith(f': {name}'):
        text = text[:-len(name) - 2]
    return text


def _with_estimate(model, estimate):
    """``model`` with the state estimate's x0 (and P0), or None when the sizes differ."""
    if estimate is None or len(estimate['x0']) != model.state_dim:
        return None
    return model.replace(**estimate)


@dataclass
class _Staged:
    """A validated parameter update waiting for the post-set callback."""

    parameters: list
    solver: Any
    touches_state: bool
    generation: int


class _GoalRun:
    """Stop flag and wake-up event of one ExecutePlan goal."""

    def __init__(self, goal_handle):
        self.goal_handle = goal_handle
        self.wake = threading.Event()
        self.stop_reason = None
        self._lock = threading.Lock()

    def stop(self, reason):
        with self._lock:
            if self.stop_reason is None:
                self.stop_reason = reason
        self.wake.set()


class _GoalSlot:
    """
    One goal at a time for one action; a newer goal preempts the running one.

    Goals are executed as executor tasks (outside any callback group), so the
    serialization is this slot's ``execute_lock``: a preempted goal is woken at
    once and leaves within one step, then the newer goal runs.
    """

    def __init__(self):
        self._lock = threading.Lock()
        self.execute_lock = threading.Lock()
        self._runs = {}
        self._active = None

    def accept(self, goal_handle):
        """Handle-accepted callback: stop the running goal, then execute this one."""
        run = _GoalRun(goal_handle)
        with self._lock:
            previous, self._active = self._active, run
            self._runs[_key(goal_handle)] = run
        if previous is not None:
            previous.stop('preempted')
        goal_handle.execute()

    def cancel(self, goal_handle):
        """Cancel callback: always accepted; the goal stops at its next check."""
        run = self._runs.get(_key(goal_handle))
        if run is not None:
            run.stop('canceled')
        return CancelResponse.ACCEPT

    def run_of(self, goal_handle):
        """Return the stop flag of an accepted goal."""
        return self._runs.get(_key(goal_handle)) or _GoalRun(goal_handle)

    def release(self, goal_handle):
        """Forget a finished goal."""
        with self._lock:
            self._runs.pop(_key(goal_handle), None)
            if self._active is not None and self._active.goal_handle is goal_handle:
                self._active = None

    def stop_all(self, reason):
        """Stop every goal of this action."""
        with self._lock:
            runs = list(self._runs.values())
        for run in runs:
            run.stop(reason)

    @property
    def busy(self):
        """Whether a goal is running or waiting."""
        return self._active is not None


class _Stats:
    """Counters and the last error, shared by all callbacks."""

    def __init__(self):
        self._lock = threading.Lock()
        self.requests = 0
        self.refused = 0
        self.internal_errors = 0
        self.plans_executed = 0
        self.last_error = ''

    def count(self, error=None, internal=False):
        with self._lock:
            self.requests += 1
            if error is not None:
                self.refused += 1
                self.last_error = error
                self.internal_errors += internal

    def note(self, error=None, plan_done=False):
        with self._lock:
            if error is not None:
                self.last_error = error
            self.plans_executed += plan_done


def _key(goal_handle):
    return bytes(goal_handle.goal_id.uuid)


class QeelgsNode(Node):
    """
    Serve the engine: parameters -> model, services, plans, command stream, diagnostics.

    Spin it with a MultiThreadedExecutor and spin :attr:`query_node` (the helper
    node of ``~/compute_min_energy``, ``~/compute_snr`` and
    ``~/compute_probability``) too, as :func:`main` does.

    Parameters
    ----------
    node_name : str
        Node name (``qeelgs``); the parameter file section must match it.
    **kwargs
        Passed to :class:`rclpy.node.Node`.

    Raises
    ------
    ModelError
        When the parameters do not form a valid model (the message names the
        parameter and the reason); the node is destroyed before raising.

    """

    def __init__(self, node_name=NODE_NAME, **kwargs):
        super().__init__(node_name, **kwargs)
        self._lock = threading.Lock()
        self._stats = _Stats()
        self._staged = None
        self._state_estimate = None
        self._state_generation = 0
        self._snr_cache = (None, None)
        try:
            self._solver = self._declare_parameters()
        except ModelError:
            self.destroy_node()
            raise
        self._max_plan_steps = self.get_parameter('max_plan_steps').value
        self._frame_id = self.get_parameter('frame_id').value
        self._publish_on_execute = self.get_parameter('execute_publish_trajectory').value
        self._validate_paths = self.get_parameter('validate_paths').value
        self._validate_seed = self.get_parameter('validate_seed').value
        self.add_pre_set_parameters_callback(self._normalize_parameters)
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)
        self._create_interfaces()
        model = self._solver.model
        self.get_logger().info(
            f'model ready: n = {model.state_dim}, m = {model.input_dim}, T = {model.horizon!r}, '
            f'dt = {model.sample_time!r}')

    # -- parameters ------------------------------------------------------------------

    def _declare_parameters(self):
        """Declare every parameter, turn integers into doubles, return the warmed solver."""
        for spec in NODE_PARAMETERS:
            try:
                self.declare_parameter(spec.name, spec.default, _node_descriptor(spec))
            except ParameterException as error:
                raise ModelError(spec.name, _declare_error(spec.name, error)) from None
        for spec in MODEL_PARAMETERS:
            try:
                self.declare_parameter(spec.name, spec.default, _model_descriptor(spec))
            except ParameterException as error:
                raise ModelError(spec.name, _declare_error(spec.name, error)) from None
        # Registered callbacks do not exist yet: this only rewrites the stored types.
        self.set_parameters([_normalized(spec, self.get_parameter(spec.name))
                             for spec in MODEL_PARAMETERS])
        values = {spec.name: model_value(spec, self.get_parameter(spec.name))
                  for spec in MODEL_PARAMETERS}
        return solver_for(model_from_parameters(values))

    def _normalize_parameters(self, parameters):
        """Pre-set callback: store integers given for double parameters as doubles."""
        try:
            return [_normalized(_MODEL_SPECS[p.name], p) if p.name in _MODEL_SPECS else p
                    for p in parameters]
        except Exception:  # noqa: B902 - never let a parameter request kill the node
            return parameters

    def _validate_parameters(self, parameters):
        """
        On-set callback: validate the whole candidate set, build and warm its solver.

        The candidate is the current parameters overlaid with ``parameters``;
        the new solver (Gramians computed) is staged for :meth:`_apply_parameters`.
        """
        self._staged = None
        try:
            return self._validate_candidate(parameters)
        except ModelError as error:
            self._stats.note(error=f'parameters: {error}')
            return SetParametersResult(successful=False, reason=str(error))
        except Exception as error:  # noqa: B902 - the reason goes back to the caller
            message = f'internal error: {type(error).__name__}: {error}'
            self.get_logger().error(f'parameter update: {message}')
            self._stats.note(error=f'parameters: {message}')
            return SetParametersResult(successful=False, reason=message)

    def _validate_candidate(self, parameters):
        changes = {}
        for parameter in parameters:
            spec = _MODEL_SPECS.get(parameter.name)
            if spec is not None:
                changes[spec.name] = model_value(spec, parameter)
        if not changes:
            return SetParametersResult(successful=True)
        values = {spec.name: model_value(spec, self.get_parameter(spec.name))
                  for spec in MODEL_PARAMETERS}
        values.update(changes)
        model = model_from_parameters(values)
        touches_state = any(name in changes for name in INITIAL_STATE_PARAMETERS)
        with self._lock:
            previous, estimate = self._solver, self._state_estimate
            generation = self._state_generation
        if not touches_state:
            model = _with_estimate(model, estimate) or model
        self._staged = _Staged(parameters, solver_for(model, previous=previous), touches_state,
                               generation)
        return SetParametersResult(successful=True)

    def _apply_parameters(self, parameters):
        """Post-set callback: swap in the staged solver and update the node-level values."""
        try:
            for parameter in parameters:
                if parameter.name == 'max_plan_steps':
                    self._max_plan_steps = parameter.value
                elif parameter.name == 'frame_id':
                    self._frame_id = parameter.value
                elif parameter.name == 'execute_publish_trajectory':
                    self._publish_on_execute = parameter.value
                elif parameter.name == 'validate_paths':
                    self._validate_paths = parameter.value
                elif parameter.name == 'validate_seed':
                    self._validate_seed = parameter.value
            staged, self._staged = self._staged, None
            if staged is None or staged.parameters is not parameters:
                return
            with self._lock:
                solver = staged.solver
                estimate = self._state_estimate
                if staged.touches_state:
                    self._state_estimate = None
                elif estimate is not None:
                    updated = _with_estimate(solver.model, estimate)
                    if updated is None:
                        self._state_estimate = None
                        self.get_logger().warning(
                            'the state estimate from ~/state no longer fits the model '
                            '(state dimension changed); using initial_state.* again')
                    elif self._state_generation != staged.generation:
                        solver = solver.with_model(updated)
                self._solver = solver
            model = solver.model
            self.get_logger().info(
                f'parameters applied: n = {model.state_dim}, m = {model.input_dim}, '
                f'T = {model.horizon!r}, dt = {model.sample_time!r}')
        except Exception as error:  # noqa: B902 - keep serving the previous model
            self.get_logger().error(f'parameter update: internal error: {error}')

    # -- interfaces ------------------------------------------------------------------

    def _create_interfaces(self):
        # Queries read an immutable solver whose Gramian cache is thread-safe: reentrant
        # (the query executor is single-threaded, but any executor may spin query_node).
        self._query_group = ReentrantCallbackGroup()
        # Goal, cancel and result requests of the actions; the goals themselves run as
        # executor tasks outside any group, one at a time per action (_GoalSlot).
        self._plan_group = MutuallyExclusiveCallbackGroup()
        self._validate_group = MutuallyExclusiveCallbackGroup()
        # State estimates and diagnostics: short, one at a time.
        self._background_group = MutuallyExclusiveCallbackGroup()

        latched = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self._trajectory_pub = self.create_publisher(
            ControlTrajectory, '~/control_trajectory', latched)
        self._command_pub = self.create_publisher(Float64MultiArray, '~/control_command', 10)
        self._diagnostics_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)

        # The scalar queries live on a helper node with its own executor (see main()): its
        # wait set is four entities, and the answer is computed in the thread that waited
        # for the request.  Their names are this node's (~/compute_min_energy, ...).
        self.query_node = rclpy.create_node(
            f'_{self.get_name()}_queries', namespace=self.get_namespace(), context=self.context,
            start_parameter_services=False, enable_rosout=False, use_global_arguments=False)
        base = self.get_fully_qualified_name()
        queries = (
            (ComputeMinEnergy, 'compute_min_energy', self._compute_min_energy),
            (ComputeSnr, 'compute_snr', self._compute_snr),
            (ComputeProbability, 'compute_probability', self._compute_probability),
        )
        self._query_services = [
            self.query_node.create_service(srv_type, f'{base}/{name}', callback,
                                           qos_profile=SERVICE_QOS,
                                           callback_group=self._query_group)
            for srv_type, name, callback in queries]
        # Plans can be large (up to max_plan_steps rows): on this node's executor, so a big
        # plan never delays the scalar queries.
        self._plan_service = self.create_service(
            PlanTrajectory, '~/plan_trajectory', self._plan_trajectory, qos_profile=SERVICE_QOS,
            callback_group=ReentrantCallbackGroup())

        self._plan_slot = _GoalSlot()
        self._validate_slot = _GoalSlot()
        self._busy = threading.Condition()
        self._busy_count = 0
        self._execute_server = ActionServer(
            self, ExecutePlan, '~/execute_plan', execute_callback=self._execute_plan,
            goal_callback=lambda goal: GoalResponse.ACCEPT,
            handle_accepted_callback=self._plan_slot.accept,
            cancel_callback=self._plan_slot.cancel, callback_group=self._plan_group)
        self._validate_server = ActionServer(
            self, Validate, '~/validate', execute_callback=self._execute_validation,
            goal_callback=lambda goal: GoalResponse.ACCEPT,
            handle_accepted_callback=self._validate_slot.accept,
            cancel_callback=self._validate_slot.cancel, callback_group=self._validate_group)

        state_qos = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                               reliability=ReliabilityPolicy.BEST_EFFORT)
        self._state_sub = self.create_subscription(
            StateEstimate, '~/state', self._on_state, state_qos,
            callback_group=self._background_group)
        period = self.get_parameter('diagnostics_period').value
        self._diagnostics_timer = self.create_timer(
            period, self._publish_diagnostics, callback_group=self._background_group)
        self.context.on_shutdown(self._on_context_shutdown)

    # -- queries ---------------------------------------------------------------------

    def _answer(self, service, response_type, compute):
        solver = self._solver
        try:
            response = compute(solver)
        except ModelError as error:
            message = str(error)
            self.get_logger().warning(f'{service}: refused: {message}', throttle_duration_sec=1.0)
            self._stats.count(error=f'{service}: {message}')
            return conversions.failure(response_type, message)
        except Exception as error:  # noqa: B902 - a bad request must never stop the node
            message = f'internal error: {type(error).__name__}: {error}'
            self.get_logger().error(f'{service}: {message}')
            self._stats.count(error=f'{service}: {message}', internal=True)
            return conversions.failure(response_type, message)
        self._stats.count()
        return response

    def _compute_min_energy(self, request, response):
        def compute(solver):
            kwargs = conversions.energy_kwargs(request, solver.model.state_dim)
            return conversions.success(response, solver.min_energy(**kwargs))
        return self._answer('compute_min_energy', ComputeMinEnergy.Response, compute)

    def _compute_snr(self, request, response):
        def compute(solver):
            kwargs = conversions.snr_kwargs(request, solver.model.state_dim)
            return conversions.success(response, solver.snr(**kwargs))
        return self._answer('compute_snr', ComputeSnr.Response, compute)

    def _compute_probability(self, request, response):
        def compute(solver):
            kwargs = conversions.probability_kwargs(request, solver.model.state_dim)
            return conversions.success(response, solver.probability_at_energy(**kwargs))
        return self._answer('compute_probability', ComputeProbability.Response, compute)

    def _plan_trajectory(self, request, response):
        def compute(solver):
            plan = self._plan(solver, conversions.plan_kwargs(request, solver.model.state_dim))
            response.trajectory = self._trajectory(plan)
            if request.publish:
                self._trajectory_pub.publish(response.trajectory)
            response.success = True
            response.message = conversions.OK
            return response
        return self._answer('plan_trajectory', PlanTrajectory.Response, compute)

    def _plan(self, solver, kwargs):
        """Check the plan's size against ``max_plan_steps``, then plan with the engine."""
        limit = self._max_plan_steps
        try:
            steps = steps_for(request_horizon(solver.model, kwargs['horizon']),
                              request_sample_time(solver.model, kwargs['sample_time']))
        except (ModelError, TypeError, ZeroDivisionError):
            steps = 0  # the engine explains what is wrong
        if steps > limit:
            raise ModelError('sample_time', f'the plan would have {steps} steps, more than '
                                            f'max_plan_steps = {limit}')
        return solver.plan(**kwargs)

    def _trajectory(self, plan):
        return conversions.trajectory_msg(plan, self.get_clock().now().to_msg(), self._frame_id)

    # -- ExecutePlan -------------------------------------------------------------------

    def _enter(self):
        with self._busy:
            self._busy_count += 1

    def _leave(self):
        with self._busy:
            self._busy_count -= 1
            self._busy.notify_all()

    def _execute(self, slot, goal_handle, body):
        self._enter()
        try:
            run = slot.run_of(goal_handle)
            with slot.execute_lock:
                return body(goal_handle, run)
        finally:
            slot.release(goal_handle)
            self._leave()

    def _execute_plan(self, goal_handle):
        return self._execute(self._plan_slot, goal_handle, self._stream)

    def _abort(self, goal_handle, result, action, error):
        """Abort a goal whose engine call failed, with the reason; the node keeps serving."""
        if isinstance(error, ModelError):
            result.message = str(error)
        else:
            result.message = f'internal error: {type(error).__name__}: {error}'
            self.get_logger().error(f'{action}: {result.message}')
        self._stats.note(error=f'{action}: {result.message}')
        self._terminate(goal_handle, 'abort')
        return result

    def _stream(self, goal_handle, run):
        """Plan, publish the trajectory, then one command per step on the node's clock."""
        result = ExecutePlan.Result()
        if run.stop_reason is not None:
            return self._finish(goal_handle, run, result, 0, 0)
        solver = self._solver
        try:
            plan = self._plan(solver, conversions.plan_kwargs(goal_handle.request,
                                                              solver.model.state_dim))
        except Exception as error:  # noqa: B902 - abort the goal, keep the node
            return self._abort(goal_handle, result, 'execute_plan', error)
        if self._publish_on_execute:
            self._trajectory_pub.publish(self._trajectory(plan))
        clock = self.get_clock()
        start = clock.now()
        published = 0
        try:
            for k in range(plan.steps + 1):
                if not self._wait_until(start, k * plan.sample_time, run):
                    break
                if k == plan.steps:
                    break  # the last row has been held until T
                command = conversions.command_msg(plan.u[k])
                self._command_pub.publish(command)
                published = k + 1
                goal_handle.publish_feedback(ExecutePlan.Feedback(
                    step=k, time_from_start=k * plan.sample_time, command=command.data))
        except Exception as error:  # noqa: B902 - e.g. the context went down mid-step
            if run.stop_reason is None:
                run.stop(f'internal error: {type(error).__name__}: {error}')
        return self._finish(goal_handle, run, result, published, plan.steps)

    def _wait_until(self, start, offset, run):
        """
        Wait until ``start + offset`` on the node's clock; False when the goal must stop.

        With system time the wait is one timed wait on the goal's event (a cancel
        or a preemption wakes it at once); with simulated time (``use_sim_time``)
        the clock is polled every :data:`SIM_TIME_POLL` seconds.
        """
        clock = self.get_clock()
        deadline = start + Duration(nanoseconds=int(round(offset * 1e9)))
        while True:
            if run.stop_reason is not None:
                return False
            if not self.context.ok():
                run.stop('shutdown')
                return False
            remaining = (deadline - clock.now()).nanoseconds * 1e-9
            if remaining <= 0.0:
                return True
            if clock.ros_time_is_active:
                remaining = min(remaining, SIM_TIME_POLL)
            run.wake.wait(remaining)

    def _finish(self, goal_handle, run, result, published, steps):
        result.steps_published = published
        reason = run.stop_reason
        if reason is None:
            result.success = True
            result.message = f'published {published} of {steps} steps'
            self._stats.note(plan_done=True)
            self._terminate(goal_handle, 'succeed')
            return result
        result.success = False
        if reason == 'canceled':
            result.message = f'canceled after {published} of {steps} steps'
            self._terminate(goal_handle, 'canceled')
        elif reason == 'preempted':
            result.message = f'preempted by a newer goal after {published} of {steps} steps'
            self._terminate(goal_handle, 'abort')
        elif reason == 'shutdown':
            result.message = f'node shutting down after {published} of {steps} steps'
            self._terminate(goal_handle, 'abort')
        else:
            result.message = f'{reason} after {published} of {steps} steps'
            self.get_logger().error(f'execute_plan: {result.message}')
            self._terminate(goal_handle, 'abort')
        return result

    def _terminate(self, goal_handle, how):
        """Set the goal's terminal state; never raises (the context may be going down)."""
        try:
            if how == 'canceled':
                # The server marks the goal CANCELING just after the cancel callback returns.
                waited = threading.Event()
                for _ in range(int(CANCEL_SETTLE_TIMEOUT / 0.001)):
                    if goal_handle.is_cancel_requested or not goal_handle.is_active:
                        break
                    waited.wait(0.001)
                if goal_handle.is_cancel_requested:
                    goal_handle.canceled()
                    return
                how = 'abort'
            if goal_handle.is_active:
                getattr(goal_handle, how)()
        except Exception:  # noqa: B902 - nothing left to report to
            pass

    # -- Validate ----------------------------------------------------------------------

    def _execute_validation(self, goal_handle):
        return self._execute(self._validate_slot, goal_handle, self._validation)

    def _validation(self, goal_handle, run):
        """Run checks 1-3 of the Monte Carlo validation on the current model, with feedback."""
        result = Validate.Result()
        if run.stop_reason is not None:
            return self._stopped_validation(goal_handle, run, result)
        goal = goal_handle.request
        solver = self._solver
        last = [-math.inf]

        def progress(fraction, estimate, se):
            now = time.monotonic()
            if fraction < 1.0 and now - last[0] < VALIDATE_FEEDBACK_PERIOD:
                return
            last[0] = now
            goal_handle.publish_feedback(Validate.Feedback(
                fraction_done=float(fraction), estimate=float(estimate), se=float(se)))

        def should_stop():
            if not self.context.ok():
                run.stop('shutdown')
            return run.stop_reason is not None

        from ..validation.checks import Stopped, validate_quick
        try:
            outcome = validate_quick(
                solver, **conversions.probability_request_kwargs(goal),
                paths=goal.paths or self._validate_paths, seed=goal.seed or self._validate_seed,
                progress=progress, should_stop=should_stop)
        except Stopped:
            return self._stopped_validation(goal_handle, run, result)
        except Exception as error:  # noqa: B902 - abort the goal, keep the node
            return self._abort(goal_handle, result, 'validate', error)
        conversions.fill(result, outcome, skip=('success', 'message'))
        result.success = True
        failed = [name for name, ok in zip(outcome.check_names, outcome.check_passed) if not ok]
        result.message = ('all checks passed' if not failed
                          else f'{len(failed)} of {len(outcome.check_names)} checks failed: '
                               + ', '.join(failed))
        self._terminate(goal_handle, 'succeed')
        return result

    def _stopped_validation(self, goal_handle, run, result):
        reason = run.stop_reason
        result.success = False
        if reason == 'canceled':
            result.message = 'canceled'
            self._terminate(goal_handle, 'canceled')
        else:
            result.message = {'preempted': 'preempted by a newer goal',
                              'shutdown': 'node shutting down'}.get(reason, str(reason))
            self._terminate(goal_handle, 'abort')
        return result

    # -- shutdown ------------------------------------------------------------------------

    def stop_plans(self, timeout=5.0):
        """Stop every running goal and wait (up to ``timeout`` s) for their callbacks to end."""
        self._on_context_shutdown()
        with self._busy:
            return self._busy.wait_for(lambda: self._busy_count == 0, timeout)

    def _on_context_shutdown(self):
        self._plan_slot.stop_all('shutdown')
        self._validate_slot.stop_all('shutdown')

    # -- state estimate ----------------------------------------------------------------

    def _on_state(self, msg):
        """
        Take x0 (and P0, when the covariance is not empty) from a state estimate.

        The new solver keeps the Gramians (same plant).  The estimate outlives
        parameter updates that leave ``initial_state.*`` alone.
        """
        try:
            with self._lock:
                solver = self._solver
                n = solver.model.state_dim
                if len(msg.mean) != n:
                    raise ModelError('mean', f'expected {n} numbers, got {len(msg.mean)}')
                if len(msg.covariance) not in (0, n * n):
                    raise ModelError('covariance', f'expected 0 or {n * n} numbers ({n}x{n} '
                                                   f'row-major), got {len(msg.covariance)}')
                estimate = {'x0': np.asarray(msg.mean, dtype=float)}
                if len(msg.covariance):
                    estimate['P0'] = np.asarray(msg.covariance, dtype=float)
                try:
                    model = solver.model.replace(**estimate)
                except ModelError as error:
                    field = {'initial_state.x0': 'mean',
                             'initial_state.P0': 'covariance'}.get(error.field, error.field)
                    raise ModelError(field, error.reason) from None
                self._solver = solver.with_model(model)
                self._state_estimate = {'x0': model.x0}
                if 'P0' in estimate:
                    self._state_estimate['P0'] = model.P0
                self._state_generation += 1
        except ModelError as error:
            self.get_logger().warning(f'~/state: ignored: {error}', throttle_duration_sec=1.0)
            self._stats.note(error=f'state: {error}')
        except Exception as error:  # noqa: B902 - a bad message must never stop the node
            self.get_logger().error(f'~/state: internal error: {type(error).__name__}: {error}')

    # -- diagnostics -------------------------------------------------------------------

    def _configured_snr(self, solver):
        cached_solver, snr = self._snr_cache
        if cached_solver is not solver:
            snr = solver.snr()
            self._snr_cache = (solver, snr)
        return snr

    def diagnostic_status(self):
        """Return the node's DiagnosticStatus: dimensions, reachability, counters, last error."""
        solver = self._solver
        model = solver.model
        stats = self._stats
        status = DiagnosticStatus(name=DIAGNOSTIC_NAME,
                                  hardware_id=self.get_fully_qualified_name())
        try:
            snr = self._configured_snr(solver)
            reachable, r2 = snr.reachable, snr.r2
        except ModelError as error:
            reachable, r2 = False, 0.0
            stats.note(error=f'diagnostics: {error}')
        if stats.internal_errors:
            status.level = DiagnosticStatus.ERROR
            status.message = f'{stats.internal_errors} internal error(s); last: {stats.last_error}'
        elif not reachable:
            status.level = DiagnosticStatus.WARN
            status.message = 'the configured direction event.w is not reachable'
        else:
            status.level = DiagnosticStatus.OK
            status.message = 'model loaded'
        values = {
            'state_dim': model.state_dim,
            'input_dim': model.input_dim,
            'horizon': model.horizon,
            'sample_time': model.sample_time or 0.0,
            'steps': model.steps or 0,
            'reachable': str(reachable).lower(),
            'r2': r2,
            'x0_source': 'state topic' if self._state_estimate is not None else 'parameters',
            'last_error': stats.last_error,
            'requests_served': stats.requests,
            'requests_refused': stats.refused,
            'plans_executed': stats.plans_executed,
            'plan_active': str(self._plan_slot.busy).lower(),
            'validation_active': str(self._validate_slot.busy).lower(),
        }
        status.values = [KeyValue(key=key, value=repr(value) if isinstance(value, float)
                                  else str(value)) for key, value in values.items()]
        return status

    def _publish_diagnostics(self):
        try:
            msg = DiagnosticArray()
            msg.header.stamp = self.get_clock().now().to_msg()
            msg.status = [self.diagnostic_status()]
            self._diagnostics_pub.publish(msg)
        except Exception as error:  # noqa: B902 - diagnostics must not stop the node
            self.get_logger().error(f'diagnostics: {type(error).__name__}: {error}',
                                    throttle_duration_sec=10.0)

    # -- lifetime ----------------------------------------------------------------------

    def destroy_node(self):
        """
        Destroy the action servers, the helper node of the queries, then this node.

        ``Node.destroy_node`` leaves waitables such as action servers alone; left
        to the garbage collector they could be finalized after the context.
        """
        for name in ('_execute_server', '_validate_server'):
            server = getattr(self, name, None)
            if server is not None:
                server.destroy()
                setattr(self, name, None)
        query_node = getattr(self, 'query_node', None)
        if query_node is not None:
            query_node.destroy_node()
            self.query_node = None
        return super().destroy_node()

    @property
    def solver(self):
        """Solver currently serving (immutable; replaced as a whole on updates)."""
        return self._solver


def _init_error(error):
    text = str(error)
    for marker in (', at /', ' at /'):
        text = text.split(marker)[0]
    text = text.replace('failed to initialize rcl: ', '')
    return f'params: {text}'


class _UniformLoader(yaml.SafeLoader):
    """SafeLoader that also reads ``1e-3`` as a float (YAML 1.2, as rcl does)."""


_UniformLoader.add_implicit_resolver(
    'tag:yaml.org,2002:float',
    re.compile(r'^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)(?:[eE][-+]?[0-9]+)?$'),
    list('-+0123456789.'))


def _uniform(tree):
    """Return ``tree`` with lists mixing integers and doubles turned into lists of doubles."""
    if isinstance(tree, dict):
        return {key: _uniform(value) for key, value in tree.items()}
    if isinstance(tree, list):
        numbers = [v for v in tree if isinstance(v, (int, float)) and not isinstance(v, bool)]
        if len(numbers) == len(tree) and any(isinstance(v, float) for v in tree):
            return [float(v) for v in tree]
        return [_uniform(v) for v in tree]
    return tree


def _mixed_params_files(argv):
    """Find the ``--params-file`` paths in ``argv`` whose YAML mixes ints and doubles in a list."""
    found = []
    for index in range(len(argv) - 1):
        if argv[index] != '--params-file':
            continue
        try:
            with open(argv[index + 1], encoding='utf-8') as stream:
                document = yaml.load(stream, Loader=_UniformLoader)
        except (OSError, yaml.YAMLError):
            continue  # rcl reports it
        if _has_mixed(document):
            found.append((index + 1, document))
    return found


def _has_mixed(tree):
    if isinstance(tree, dict):
        return any(_has_mixed(value) for value in tree.values())
    if isinstance(tree, list):
        kinds = {type(v) for v in tree}
        return kinds == {int, float} or any(_has_mixed(v) for v in tree)
    return False


def _init(args):
    """
    ``rclpy.init``; lists mixing integers and doubles in a parameter file are read as doubles.

    rcl's parser refuses ``[0.5, 0, 0]`` ("Sequence should be of same type"),
    so such a file is read with PyYAML, those lists are written as doubles into
    a temporary copy, and rcl reads the copy.  Returns the rewritten paths.
    """
    argv = list(sys.argv if args is None else args)
    mixed = _mixed_params_files(argv)
    if not mixed:
        rclpy.init(args=args)
        return []
    originals = [argv[index] for index, _ in mixed]
    with tempfile.TemporaryDirectory(prefix='qeelgs_params_') as directory:
        for index, document in mixed:
            path = os.path.join(directory, f'params_{index}.yaml')
            with open(path, 'w', encoding='utf-8') as stream:
                yaml.safe_dump(_uniform(document), stream)
            argv[index] = path
        rclpy.init(args=argv)
    return originals


def main(args=None):
    """Run the node until SIGINT or SIGTERM; return the exit code (2: bad parameters)."""
    # From the main thread, before any executor thread: the same kernels as offline.
    use_single_blas_thread()
    try:
        uniform = _init(args)
    except Exception as error:  # noqa: B902 - rcl reports unreadable parameter files here
        sys.stderr.write(f'qeelgs_node: error: {_init_error(error)}\n')
        return 2
    try:
        node = QeelgsNode()
        for path in uniform:
            node.get_logger().info(f'{path}: lists mixing integers and doubles read as doubles')
    except ModelError as error:
        hint = ''
        if error.reason == 'is required':
            hint = (' (give the parameters with --ros-args --params-file FILE; the file needs '
                    "a section for this node's name or /**)")
        sys.stderr.write(f'qeelgs_node: error: {error}{hint}\n')
        rclpy.try_shutdown()
        return 2
    except KeyboardInterrupt:
        rclpy.try_shutdown()
        return 0
    executor = MultiThreadedExecutor(num_threads=EXECUTOR_THREADS)
    executor.add_node(node)
    queries = SingleThreadedExecutor()
    queries.add_node(node.query_node)
    spinner = Spinner(queries, node.query_node, 'qeelgs-queries')
    try:
        _spin(executor, node.context)
    finally:
        node.stop_plans()
        spinner.stop()
        queries.shutdown()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


class Spinner:
    """
    Spin an executor in a background thread until :meth:`stop`.

    The thread calls ``spin_once`` in a loop, so stopping needs no call into the
    executor from another thread while it waits: :meth:`stop` sets a flag,
    triggers a guard condition of ``node`` (its empty callback ends the current
    ``spin_once``) and joins the thread; the caller then shuts the executor down.

    Parameters
    ----------
    executor : rclpy.executors.Executor
        The executor, with its nodes added.
    node : rclpy.node.Node
        One of them; it holds the wake-up guard condition.
    name : str
        Name of the thread.
    period : float
        Timeout of each ``spin_once`` [s] (a context shut down by a signal is
        noticed within it).

    """

    def __init__(self, executor, node, name='spinner', period=0.5):
        self._executor = executor
        self._node = node
        self._context = node.context
        self._period = period
        self._stop = threading.Event()
        self._wakeup = node.create_guard_condition(lambda: None)
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def _run(self):
        try:
            while not self._stop.is_set() and self._context.ok():
                self._executor.spin_once(timeout_sec=self._period)
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        except Exception:  # noqa: B902 - only when the context is already down
            if self._context.ok() and not self._stop.is_set():
                raise

    def stop(self, timeout=10.0):
        """Stop the loop and join the thread; return whether it ended."""
        self._stop.set()
        try:
            self._wakeup.trigger()
        except Exception:  # noqa: B902 - already destroyed with the context
            pass
        self._thread.join(timeout)
        ended = not self._thread.is_alive()
        if ended:
            self._node.destroy_guard_condition(self._wakeup)
        return ended


def _spin(executor, context):
    """
    Spin ``executor`` until shutdown; SIGINT and SIGTERM end it without a traceback.

    rclpy's signal handler shuts the context down; an executor that is building
    its wait set at that moment raises an RCLError ("the given context is not
    valid"), which is the same clean end.
    """
    try:
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:  # noqa: B902 - only when the context is already down
        if context.ok():
            raise


if __name__ == '__main__':
    sys.exit(main())
