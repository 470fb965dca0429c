"""
The node's ROS parameters: declared from :mod:`qeelgs_ros.params.table`, updated atomically.

Three callbacks per update: the pre-set one stores integers given for
doubles as doubles, the on-set one validates the whole candidate set and
builds its warmed solver (the only place that decides), the post-set one
swaps that solver in.  A read-only parameter given with the value it has is
left out of an update instead of refused, so the node's own dump
(``ros2 param dump``) loads back as a whole (``ros2 param load``).

A schedule's segment fields (``system.<segment>.duration|A|B|Sigma|R``) are
declared for the names of ``system.segments`` in the start-up file.  A node
created with ``allow_undeclared_parameters`` takes the fields of new segment
names in a run-time update that lists them in ``system.segments``; the on-set
callback refuses any other name the node does not know.
"""

from dataclasses import dataclass, replace
import functools
from typing import Any

import numpy as np
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.exceptions import ParameterException
from rclpy.parameter import Parameter

from ..engine import ModelError, solver_for
from ..engine.schedule import RESERVED_NAMES, SEGMENT_NAME
from ..params.model_parameters import model_from_parameters, segment_names
from ..params.table import (EXECUTION_PARAMETERS, MODEL_PARAMETERS, NODE_PARAMETERS,
                            SEGMENT_PARAMETERS, segment_parameters)

__all__ = ['INITIAL_STATE_PARAMETERS', 'ParameterCallbacks', 'segment_spec', 'spec_for',
           'UNCHANGED_READ_ONLY', 'descriptor', 'model_value', 'normalized']

#: The model parameters that belong to the initial state (see the ``~/state`` callback).
INITIAL_STATE_PARAMETERS = ('initial_state.x0', 'initial_state.P0')
#: Reason of the success of setting a read-only parameter to the value it has.
UNCHANGED_READ_ONLY = 'read-only, unchanged'
#: Node-level parameters and the attribute of the node that mirrors each.
NODE_ATTRIBUTES = {
    'max_plan_steps': 'max_plan_steps',
    'frame_id': 'frame_id',
    'execute_publish_trajectory': 'publish_on_execute',
    'validate_paths': 'validate_paths',
    'validate_seed': 'validate_seed',
}

_MODEL_SPECS = {spec.name: spec for spec in MODEL_PARAMETERS}
#: The parameters whose values the pre-set callback normalizes.
_SPECS = dict(_MODEL_SPECS, **{spec.name: spec for spec in EXECUTION_PARAMETERS})
_WANTED = {'int': 'an integer', 'double': 'a number', 'double_array': 'a list of numbers',
           'string_array': 'a list of segment names'}
_CONSTRAINTS = {
    'int': 'integer; 0 infers n from system.A',
    'double': 'integer or double',
    'double_array': 'list of integers or of doubles, flat row-major; [] means not given',
    'string_array': 'list of segment names; [] means one constant plant',
}
#: The segment template's specs by field name.
_SEGMENT_TEMPLATES = {spec.name.rsplit('.', 1)[1]: spec for spec in SEGMENT_PARAMETERS}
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


#: String parameters that also take a list (of names).
_LISTS_AS_TEXT = ('joints',)
#: Array types: an empty list of any of them means [] (``ros2 param set ... "[]"`` sends an
#: empty BOOL_ARRAY, ``ros2 param load`` of ``[]`` an empty BYTE_ARRAY).
_ARRAY_TYPES = (Parameter.Type.BYTE_ARRAY, Parameter.Type.BOOL_ARRAY,
                Parameter.Type.INTEGER_ARRAY, Parameter.Type.DOUBLE_ARRAY,
                Parameter.Type.STRING_ARRAY)


def _empty_array(parameter):
    return parameter.type_ in _ARRAY_TYPES and len(parameter.value) == 0


def _short(value, limit=60):
    text = repr(value)
    return text if len(text) <= limit else text[:limit - 3] + '...'


@functools.lru_cache(maxsize=4096)
def segment_spec(name):
    """Return the spec of a segment field ``system.<segment>.<field>``, or None."""
    parts = name.split('.')
    if (len(parts) != 3 or parts[0] != 'system' or parts[2] not in _SEGMENT_TEMPLATES
            or not SEGMENT_NAME.match(parts[1]) or parts[1] in RESERVED_NAMES):
        return None
    return replace(_SEGMENT_TEMPLATES[parts[2]], name=name)


def spec_for(name):
    """Return the spec of a model, segment or execution parameter, or None."""
    spec = _SPECS.get(name)
    return spec if spec is not None else segment_spec(name)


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
        if _empty_array(parameter):
            return []
    if kind == 'string_array':
        if type_ == Parameter.Type.STRING_ARRAY:
            return [str(item) for item in value]
        if _empty_array(parameter):
            return []
    if type_ == Parameter.Type.NOT_SET:
        if spec.required:
            raise ModelError(spec.name, 'cannot be unset (it is required)')
        raise ModelError(spec.name,
                         f'cannot be unset; give {_short(spec.default)} for the default')
    raise ModelError(spec.name, f'expected {_WANTED[spec.kind]}, got {_TYPE_WORDS[type_]} '
                                f'{_short(value)}')


def normalized(spec, parameter):
    """
    Return the parameter with integers turned into doubles where doubles are expected.

    An empty list of any element type, or no value, given for a list
    parameter becomes an empty DOUBLE_ARRAY (for ``joints``, a string
    parameter that takes a list, the empty string).
    """
    type_ = parameter.type_
    if spec.name in _LISTS_AS_TEXT and (type_ == Parameter.Type.NOT_SET
                                        or _empty_array(parameter)):
        return Parameter(parameter.name, Parameter.Type.STRING, spec.default)
    if spec.kind == 'double' and type_ == Parameter.Type.INTEGER:
        return Parameter(parameter.name, Parameter.Type.DOUBLE, float(parameter.value))
    if spec.kind == 'string_array' and (type_ == Parameter.Type.NOT_SET
                                        or _empty_array(parameter)):
        return Parameter(parameter.name, Parameter.Type.STRING_ARRAY, [])
    if spec.kind == 'double_array' and (
            type_ == Parameter.Type.INTEGER_ARRAY or type_ == Parameter.Type.NOT_SET
            or _empty_array(parameter)):
        values = [] if parameter.value is None else np.asarray(parameter.value, float).tolist()
        return Parameter(parameter.name, Parameter.Type.DOUBLE_ARRAY, values)
    return parameter


def descriptor(spec):
    """Return the ParameterDescriptor of a table entry (ranges, read-only, dynamic typing)."""
    text = spec.description + (' Required.' if spec.required else '')
    result = ParameterDescriptor(description=text, read_only=spec.read_only)
    if not spec.node_only:
        # Model parameters take integers where doubles are expected (pre-set callback).
        result.additional_constraints = _CONSTRAINTS[spec.kind]
        result.dynamic_typing = True
    if spec.minimum is not None and spec.kind == 'int':
        result.integer_range = [IntegerRange(from_value=int(spec.minimum),
                                             to_value=int(spec.maximum), step=1)]
    elif spec.minimum is not None and spec.kind == 'double':
        result.floating_point_range = [FloatingPointRange(from_value=float(spec.minimum),
                                                          to_value=float(spec.maximum))]
    return result


def _declare_error(name, error):
    """Return the reason of an rclpy declaration error, without rclpy's wrapping."""
    text = str(error.args[0]) if error.args else str(error)
    text = text.split('Reason: ', 1)[-1]
    if text.endswith(f': {name}'):
        text = text[:-len(name) - 2]
    return text


def with_estimate(model, estimate):
    """``model`` with the state estimate's x0 (and P0), or None when the sizes differ."""
    if estimate is None or len(estimate['x0']) != model.state_dim:
        return None
    return model.replace(**estimate)


@dataclass
class _Staged:
    """A validated parameter update waiting for the post-set callback."""

    parameters: list
    configured: Any
    solver: Any
    touches_state: bool
    generation: int


class ParameterCallbacks:
    """The parameter side of :class:`~qeelgs_ros.node.qeelgs_node.QeelgsNode` (a mixin)."""

    def declare_parameter(self, name, value=None, descriptor=None, ignore_override=False):
        """
        Declare a parameter (:meth:`rclpy.node.Node.declare_parameter`), stored normalized.

        rcl gives a file's ``[]`` no value; a list parameter of the table
        (``system.R``, ``max_command``, ``joints``, ...) given so is stored as its
        empty value, so the node's dump shows ``[]`` (or ``''``), never ``null``,
        which ``ros2 param load`` could not set back.
        """
        self._declaring = name  # the on-set callback sees the name before it exists
        try:
            parameter = super().declare_parameter(name, value, descriptor, ignore_override)
        finally:
            self._declaring = None
        spec = spec_for(name)
        if spec is None or parameter.type_ != Parameter.Type.NOT_SET:
            return parameter
        stored = normalized(spec, parameter)
        if stored.type_ == Parameter.Type.NOT_SET:
            return parameter  # a required scalar without a value: refused when configured
        self.set_parameters([stored])
        return self.get_parameter(name)

    def set_parameters_atomically(self, parameter_list):
        """
        Set ``parameter_list`` at once (:meth:`rclpy.node.Node.set_parameters_atomically`).

        Both parameter services (``~/set_parameters``, which ``ros2 param load``
        calls one parameter at a time, and ``~/set_parameters_atomically``) come
        here.  A read-only parameter (``diagnostics_period``, rclpy's
        ``start_type_description_service``) given with the value it already
        has is left out: setting it changes nothing, so it succeeds with the
        reason ``read-only, unchanged``.  Any other value of it is refused as
        rclpy refuses it.
        """
        changing = [p for p in parameter_list if not self._unchanged_read_only(p)]
        if parameter_list and not changing:
            return SetParametersResult(successful=True, reason=UNCHANGED_READ_ONLY)
        return super().set_parameters_atomically(changing)

    def _unchanged_read_only(self, parameter):
        if not self.has_parameter(parameter.name):
            return False
        if not self.describe_parameter(parameter.name).read_only:
            return False
        current = self.get_parameter(parameter.name)
        return (current.type_ == parameter.type_
                and current.get_parameter_value() == parameter.get_parameter_value())

    def declare_from_table(self, tolerant=False):
        """
        Declare every parameter, turn integers into doubles, register the set callbacks.

        A node-level value the file gives with a wrong type or out of range is
        refused with :class:`ModelError`; with ``tolerant`` (the lifecycle node)
        it is declared with its default instead and the reason is kept in
        ``self._declaration_errors`` until the parameter is set again.
        """
        self._declaration_errors = {}
        self._segment_specs = {}
        for spec in NODE_PARAMETERS + MODEL_PARAMETERS:
            self._declare_spec(spec, tolerant)
        self._declare_segments(tolerant)
        for spec in NODE_PARAMETERS:
            setattr(self, NODE_ATTRIBUTES.get(spec.name, spec.name),
                    self.get_parameter(spec.name).value)
        # Registered callbacks do not exist yet: this only rewrites the stored types.  A
        # required scalar the file does not give stays without a value (setting NOT_SET
        # would undeclare it) and is refused by model_from_declared() as "is required".
        stored = [normalized(spec, self.get_parameter(spec.name)) for spec in self._model_specs()]
        self.set_parameters([p for p in stored if p.type_ != Parameter.Type.NOT_SET])
        self.add_pre_set_parameters_callback(self.pre_set_parameters_callback)
        self.add_on_set_parameters_callback(self.on_set_parameters_callback)
        self.add_post_set_parameters_callback(self.post_set_parameters_callback)

    def _declare_spec(self, spec, tolerant):
        """Declare one parameter of the table; a bad file value is refused (or kept, tolerant)."""
        try:
            self.declare_parameter(spec.name, spec.default, descriptor(spec))
        except ParameterException as error:
            reason = ModelError(spec.name, _declare_error(spec.name, error))
            if not tolerant:
                raise reason from None
            self.declare_parameter(spec.name, spec.default, descriptor(spec),
                                   ignore_override=True)
            self._declaration_errors[spec.name] = str(reason)

    def _declare_segments(self, tolerant):
        """Declare ``system.<segment>.<field>`` for each name of the file's ``system.segments``."""
        name = 'system.segments'
        try:
            names = segment_names({name: model_value(_MODEL_SPECS[name],
                                                     self.get_parameter(name))})
        except ModelError as error:
            if not tolerant:
                raise
            self._declaration_errors[name] = str(error)
            return
        for segment in names:
            for spec in segment_parameters(segment):
                self._declare_spec(spec, tolerant)
                self._segment_specs[spec.name] = spec

    def _model_specs(self):
        """Return the model parameters' specs with those of the segment fields the node has."""
        return MODEL_PARAMETERS + tuple(self._segment_specs.values())

    def _declared_values(self):
        """Return the model values of the current parameters (None: a required one unset)."""
        values = {}
        for spec in self._model_specs():
            parameter = self.get_parameter(spec.name)
            values[spec.name] = (None if parameter.type_ == Parameter.Type.NOT_SET
                                 and spec.required else model_value(spec, parameter))
        return values

    def model_from_declared(self):
        """Return the model of the current parameters, or raise :class:`ModelError`."""
        for reason in self._declaration_errors.values():
            name, _, words = reason.partition(': ')
            raise ModelError(name, words)
        return model_from_parameters(self._declared_values())

    def configure_solver(self):
        """Build the warmed solver of the current parameters and serve it (or raise)."""
        model = self.model_from_declared()
        if self.has_parameter(EXECUTION_PARAMETERS[0].name):
            self.execution_settings(model.input_dim)  # joints, max_command must fit the model
        solver = solver_for(model)
        with self._lock:
            self._configured, self._solver = model, solver
            self._state_estimate = None
        return solver

    def release_solver(self):
        """Forget the model, its solver (and Gramians) and the state estimate."""
        with self._lock:
            self._configured = self._solver = self._state_estimate = None
        self._snr_cache = (None, None)

    def pre_set_parameters_callback(self, parameters):
        """
        Pre-set callback: store integers given for double parameters as doubles.

        An empty list of any type, or no value, given for a list parameter is
        stored as its empty value (``[]``; ``''`` for ``joints``), as a dump
        writes it.
        """
        normal = []
        for parameter in parameters:
            spec = spec_for(parameter.name)
            normal.append(parameter if spec is None else normalized(spec, parameter))
        return normal

    def on_set_parameters_callback(self, parameters):
        """
        On-set callback: validate the whole candidate set, build and warm its solver.

        The candidate is the current parameters overlaid with ``parameters``;
        the new solver (Gramians computed) is staged for the post-set callback.
        """
        self._staged = None
        try:
            return self._stage(parameters)
        except ModelError as error:
            self._stats.note(error=f'parameters: {error}')
            return SetParametersResult(successful=False, reason=str(error))
        except (ArithmeticError, np.linalg.LinAlgError, MemoryError) as error:
            message = f'internal error: {type(error).__name__}: {error}'
            self.get_logger().error(f'parameter update: {message}')
            self._stats.note(error=f'parameters: {message}')
            return SetParametersResult(successful=False, reason=message)

    def _stage(self, parameters):
        specs = {spec.name: spec for spec in self._model_specs()}
        changes = {}
        for parameter in parameters:
            spec = specs.get(parameter.name) or segment_spec(parameter.name)
            if spec is not None:
                changes[parameter.name] = model_value(spec, parameter)
        self._check_unknown(parameters, changes)
        if not changes or self._configured is None:
            # Not configured (lifecycle): values are only type-checked; configure decides.
            return SetParametersResult(successful=True)
        values = self._declared_values()
        values.update(changes)
        model = model_from_parameters(values)
        touches_state = any(name in changes for name in INITIAL_STATE_PARAMETERS)
        with self._lock:
            previous, estimate = self._solver, self._state_estimate
            generation = self._state_generation
        serving = model
        if not touches_state:
            serving = with_estimate(model, estimate) or model
        self._staged = _Staged(parameters, model, solver_for(serving, previous=previous),
                               touches_state, generation)
        return SetParametersResult(successful=True)

    def _check_unknown(self, parameters, changes):
        """
        Refuse a name the node does not have, unless it is a field of a segment being listed.

        Only a node created with ``allow_undeclared_parameters`` gets here with such a name.
        """
        listed = None
        for parameter in parameters:
            if self.has_parameter(parameter.name) or parameter.name == getattr(
                    self, '_declaring', None):
                continue
            spec = segment_spec(parameter.name)
            if spec is None:
                raise ModelError(parameter.name, 'is not a parameter of this node')
            if listed is None:
                current = self.get_parameter('system.segments')
                listed = set(changes.get('system.segments', model_value(
                    _MODEL_SPECS['system.segments'], current)))
            segment = parameter.name.split('.')[1]
            if segment not in listed:
                raise ModelError(parameter.name, f'segment {segment!r} is not in '
                                 'system.segments: a new segment is set with its name, in one '
                                 'atomic update')

    def post_set_parameters_callback(self, parameters):
        """Post-set callback: swap in the staged solver and update the node-level values."""
        for parameter in parameters:
            self._declaration_errors.pop(parameter.name, None)
            spec = segment_spec(parameter.name)
            if spec is not None and parameter.name not in self._segment_specs:
                self._segment_specs[parameter.name] = spec
            if parameter.name in NODE_ATTRIBUTES:
                setattr(self, NODE_ATTRIBUTES[parameter.name], parameter.value)
        staged, self._staged = self._staged, None
        if staged is None or staged.parameters is not parameters:
            return
        with self._lock:
            solver = staged.solver
            estimate = self._state_estimate
            if staged.touches_state:
                self._state_estimate = None
            elif estimate is not None:
                reason = 'state dimension changed'
                try:
                    updated = with_estimate(solver.model, estimate)
                except ModelError as error:
                    updated, reason = None, str(error)
                if updated is None:
                    self._state_estimate = None
                    self.get_logger().warning(
                        f'the state estimate from ~/state no longer fits the model ({reason}); '
                        'using initial_state.* again')
                elif self._state_generation != staged.generation:
                    solver = solver.with_model(updated)
            self._configured, self._solver = staged.configured, solver
        model = solver.model
        self.get_logger().info(
            f'parameters applied: n = {model.state_dim}, m = {model.input_dim}, '
            f'T = {model.horizon!r}, dt = {model.sample_time!r}')
