"""
Random sequences of valid and invalid parameter updates; the node must never serve a mix.

The update generator and the checks of the parameter fault tests, and their
long run (:func:`run`, the ``slow`` test of
``test/robustness/test_parameter_faults.py``)::

    python tools/parameter_faults.py                          # 300 sequences of 8 updates
    python tools/parameter_faults.py --sequences 20 --seed 4
    python tools/parameter_faults.py --seed 1 --only 37       # one sequence again

The run starts ``qeelgs_node`` on ``config/drone_altitude.yaml`` (DDS
discovery on loopback, its own ``ROS_DOMAIN_ID``).  Each sequence starts from
one of the four files in ``config/`` (set atomically, dimensions change) and
applies ``--length`` random updates through ``~/set_parameters_atomically``
(most) or ``~/set_parameters`` (one parameter at a time).  About half of
the updates are invalid: Sigma not symmetric positive definite, NaN or inf
entries, wrong sizes, ``T <= 0``, ``dt`` not dividing ``T``, a zero ``w``,
``P0`` not PSD, ``R`` not SPD, a plant whose Gramians overflow, a
``state_dim`` that does not fit, the wrong types, an unset value, a
read-only, undeclared or out-of-range node parameter, and atomic updates
that pair a valid change with an invalid one.

The expected outcome of every update comes from the engine in this process:
the candidate parameters (current ones overlaid with the update) are turned
into a model and a warmed solver (``model_from_parameters``, ``solver_for``);
a ``ModelError`` means the node must refuse the update with a reason naming
the same field.  Faults that rclpy itself refuses (read-only, undeclared,
static type, range) must be refused with a reason.  After every update:

* ``~/get_parameters`` must return the expected values (the old ones after a
  refusal: an atomic update is all or nothing);
* probes (min_energy, snr, probability_at_energy, plan with its header's
  ``frame_id``, min_energy with an explicit w) must equal the engine's answers
  on the expected model exactly (bit for bit or within a relative 1e-12);
* meanwhile a second client queries min_energy and snr without pause; each of
  its answers must equal the engine's answer on one of the models that could
  have been serving between sending the request and receiving the answer
  (the one in effect, or one being set then); an answer that mixes two
  models, or comes from a refused update, matches none.

The exit status is 1 when any update's outcome, any parameter value or any
answer differs, when anything is lost, or the node crashes or logs a
traceback or an internal error; else 0.
"""

from collections import Counter
from dataclasses import dataclass, field
import math
import os
import random
import sys
import threading
import time

import numpy as np
from support import fuzz
from support.paths import CONFIG

CONFIGS = ('drone_altitude.yaml', 'planar_base.yaml', 'manipulator_joint_r.yaml',
           'reference_n3m2.yaml')
#: Node-level parameters that an update may change, with the node's defaults.
NODE_DEFAULTS = {'max_plan_steps': 1_000_000, 'frame_id': '', 'execute_publish_trajectory': True,
                 'validate_paths': 200_000, 'validate_seed': 0}


def model_specs():
    """Return the model parameters' specs by name (the engine's table)."""
    from qeelgs_ros.params import MODEL_PARAMETERS
    return {spec.name: spec for spec in MODEL_PARAMETERS}


def plain_parameters(flat):
    """Return a parameter file's model values as the node stores them (doubles, lists)."""
    out = {}
    for name, spec in model_specs().items():
        value = flat.get(name, spec.default)
        if value is None:
            continue  # required and absent: the file itself is refused
        if spec.kind == 'double_array':
            value = [float(v) for v in np.asarray(value, dtype=float).ravel()]
        elif spec.kind == 'string_array':
            value = [str(v) for v in value]
        elif spec.kind == 'double':
            value = float(value)
        else:
            value = int(value)
        out[name] = value
    return out


def base_parameters():
    """Return the model values of the four parameter files, by file name."""
    from qeelgs_ros.params import load_parameter_file
    return {name: plain_parameters(load_parameter_file(os.path.join(CONFIG, name)))
            for name in CONFIGS}


# -- updates -------------------------------------------------------------------------------

@dataclass
class Change:
    """
    One parameter of an update.

    ``value`` is sent as given (``None``: NOT_SET); ``ros_type`` forces a ROS type
    (e.g. DOUBLE_ARRAY for an empty list); ``rclpy`` marks a change that rclpy
    refuses before the node sees it (read-only, undeclared, static type, range).
    """

    name: str
    value: object
    ros_type: object = None
    rclpy: bool = False

    def parameter(self):
        from rclpy.parameter import Parameter
        if self.value is None:
            return Parameter(self.name, Parameter.Type.NOT_SET, None)
        if self.ros_type is not None:
            return Parameter(self.name, self.ros_type, self.value)
        return Parameter(self.name, value=self.value)


@dataclass
class Update:
    """An update: changes sent together (``atomic``) or one at a time; ``label`` says what."""

    changes: list
    atomic: bool = True
    label: str = ''

    def describe(self, limit=400):
        def short(value):
            text = repr(value)
            return text if len(text) <= 60 else text[:57] + '...'
        text = ', '.join(f'{c.name}={short(c.value)}' for c in self.changes)
        how = 'atomic' if self.atomic else 'one by one'
        text = f'[{self.label}] {how}: {text}'
        return text if len(text) <= limit else text[:limit - 3] + '...'


@dataclass
class State:
    """What the node must hold: the model values, the node-level values."""

    model: dict
    node: dict = field(default_factory=lambda: dict(NODE_DEFAULTS))

    def copy(self):
        return State(dict(self.model), dict(self.node))


def _spd(rng, n, scale=1.0):
    factor = np.array([[rng.gauss(0, 1) for _ in range(n)] for _ in range(n)])
    return (scale * (factor @ factor.T + 0.1 * np.eye(n))).ravel().tolist()


def _psd(rng, n):
    rank = rng.randrange(0, n + 1)
    factor = np.array([[rng.gauss(0, 0.1) for _ in range(rank)] for _ in range(n)])
    return (factor @ factor.T if rank else np.zeros((n, n))).ravel().tolist()


def _matrix(rng, rows, cols, scale=1.0):
    return [rng.gauss(0, scale) for _ in range(rows * cols)]


def dims(values):
    """(n, m) of a model's values (a schedule's: its first segment's)."""
    segments = values.get('system.segments') or []
    plant = f'system.{segments[0]}.' if segments else 'system.'
    n = int(round(math.sqrt(len(values[plant + 'A']))))
    return n, len(values[plant + 'B']) // n


class UpdateGenerator:
    """Random valid and invalid updates of a :class:`State`."""

    def __init__(self, rng, bases):
        self.rng = rng
        self.bases = bases

    def reset(self):
        """Return an atomic update to one of the parameter files (all parameters)."""
        name = self.rng.choice(CONFIGS)
        values = self.bases[name]
        changes = [Change(key, value, self._array_type(value)) for key, value in values.items()]
        changes += [Change(key, value) for key, value in NODE_DEFAULTS.items()]
        return Update(changes, True, f'reset to {name}')

    @staticmethod
    def _array_type(value):
        from rclpy.parameter import Parameter
        if isinstance(value, list) and not value:
            return Parameter.Type.DOUBLE_ARRAY
        return None

    def update(self, state):
        """Return a random update: valid (about half) or one of the faults."""
        rng = self.rng
        if rng.random() < 0.5:
            update = self.valid(state)
        else:
            update = self.invalid(state)
        if len(update.changes) > 1 and rng.random() < 0.15 and update.label != 'dimensions':
            update.atomic = False  # through ~/set_parameters, one at a time
        elif len(update.changes) == 1 and rng.random() < 0.2:
            update.atomic = False
        return update

    def _context(self, state):
        """Return the generator, the model values, (n, m), the horizon and the sample time."""
        values = state.model
        return self.rng, values, dims(values), values['horizon'], values['sample_time']

    def valid(self, state):
        rng, values, (n, m), T, dt = self._context(state)
        kind = rng.choice(('Sigma', 'A', 'B', 'w', 'threshold', 'x0', 'P0', 'R', 'horizon',
                           'sample_time', 'dimensions', 'node', 'event', 'int-array'))
        if kind == 'Sigma':
            return Update([Change('system.Sigma', _spd(rng, n, 10 ** rng.uniform(-2, 1)))],
                          label='valid Sigma')
        if kind == 'A':
            A = np.array(_matrix(rng, n, n)).reshape(n, n) - rng.uniform(0, 2) * np.eye(n)
            return Update([Change('system.A', A.ravel().tolist())], label='valid A')
        if kind == 'B':
            changes = [Change('system.B', _matrix(rng, n, m))]
            return Update(changes, label='valid B')
        if kind == 'w':
            return Update([Change('event.w', _matrix(rng, n, 1))], label='valid w')
        if kind == 'threshold':
            return Update([Change('event.threshold', rng.gauss(0, 1))], label='valid threshold')
        if kind == 'x0':
            value = [] if rng.random() < 0.3 else _matrix(rng, n, 1, 0.5)
            return Update([Change('initial_state.x0', value, self._array_type(value))],
                          label='valid x0')
        if kind == 'P0':
            value = [] if rng.random() < 0.3 else _psd(rng, n)
            return Update([Change('initial_state.P0', value, self._array_type(value))],
                          label='valid P0')
        if kind == 'R':
            value = [] if rng.random() < 0.3 else _spd(rng, m)
            return Update([Change('system.R', value, self._array_type(value))], label='valid R')
        if kind == 'horizon':
            if dt:
                return Update([Change('horizon', dt * rng.randint(1, 40))], label='valid T')
            return Update([Change('horizon', rng.uniform(0.1, 5.0))], label='valid T')
        if kind == 'sample_time':
            value = 0.0 if rng.random() < 0.2 else T / rng.choice((1, 2, 5, 10, 20, 50))
            return Update([Change('sample_time', value)], label='valid dt')
        if kind == 'event':
            return Update([Change('event.w', _matrix(rng, n, 1)),
                           Change('event.threshold', rng.gauss(0, 1)),
                           Change('initial_state.x0', _matrix(rng, n, 1, 0.5))],
                          label='valid event and x0')
        if kind == 'int-array':
            A = [float(rng.randint(-2, 2)) for _ in range(n * n)]
            for i in range(n):
                A[i * n + i] = -3.0
            return Update([Change('system.A', [int(v) for v in A])], label='valid A (integers)')
        if kind == 'node':
            name = rng.choice(('max_plan_steps', 'frame_id', 'execute_publish_trajectory',
                               'validate_paths', 'validate_seed'))
            value = {'max_plan_steps': rng.choice((1, 5, 100, 1_000_000)),
                     'frame_id': rng.choice(('', 'map', 'base_link', 'odom\u00e9')),
                     'execute_publish_trajectory': rng.random() < 0.5,
                     'validate_paths': rng.choice((1, 1000, 200_000)),
                     'validate_seed': rng.choice((0, 1, 2 ** 32 - 1))}[name]
            return Update([Change(name, value)], label='valid node parameter')
        # dimensions: a whole new model of another size, atomically
        n2, m2 = rng.randint(1, 4), rng.randint(1, 3)
        T2 = rng.choice((0.5, 1.0, 2.0))
        A = np.array(_matrix(rng, n2, n2)).reshape(n2, n2) - 1.5 * np.eye(n2)
        changes = [Change('system.state_dim', rng.choice((0, n2))),
                   Change('system.A', A.ravel().tolist()),
                   Change('system.B', _matrix(rng, n2, m2)),
                   Change('system.Sigma', _spd(rng, n2, 0.1)),
                   Change('system.R', _spd(rng, m2) if rng.random() < 0.4 else [],
                          self._array_type([])),
                   Change('event.w', _matrix(rng, n2, 1)),
                   Change('event.threshold', rng.gauss(0, 0.3)),
                   Change('initial_state.x0', _matrix(rng, n2, 1, 0.3)),
                   Change('initial_state.P0', _psd(rng, n2) if rng.random() < 0.4 else [],
                          self._array_type([])),
                   Change('horizon', T2),
                   Change('sample_time', T2 / rng.choice((5, 10, 20)))]
        for change in changes:
            if isinstance(change.value, list) and change.value:
                change.ros_type = None
        return Update(changes, label='dimensions')

    def invalid(self, state, label=None):
        """Return one fault (``label``: that one, else a random one) of the current state."""
        faults = self.faults(state)
        label = label or self.rng.choice(sorted(faults))
        return Update(faults[label], True, label)

    def faults(self, state):
        """Return every fault of the current state: {label: changes}."""
        from rclpy.parameter import Parameter
        rng, values, (n, m), T, dt = self._context(state)
        nan = rng.choice((math.nan, math.inf, -math.inf))
        bad_sigma = np.eye(n)
        bad_sigma[-1, -1] = -0.5
        asym = np.eye(n) * 0.3
        if n > 1:
            asym[0, 1] = 0.2
        faults = {
            'Sigma not SPD': [Change('system.Sigma', bad_sigma.ravel().tolist())],
            'Sigma zero': [Change('system.Sigma', [0.0] * (n * n))],
            'Sigma not symmetric': [Change('system.Sigma', asym.ravel().tolist())],
            'Sigma wrong size': [Change('system.Sigma', _spd(rng, n + 1))],
            'Sigma NaN': [Change('system.Sigma', [nan] + _spd(rng, n)[1:])],
            'A wrong size': [Change('system.A', _matrix(rng, n, n) + [1.0])],
            'A NaN': [Change('system.A', [nan] * (n * n))],
            'A overflows': [Change('system.A', (np.eye(n) * 800.0).ravel().tolist())],
            'A huge norm': [Change('system.A', (np.eye(n) * 1e13).ravel().tolist())],
            'B wrong size': [Change('system.B', _matrix(rng, n, m) + [0.5])],
            'B empty': [Change('system.B', [], Parameter.Type.DOUBLE_ARRAY)],
            'T zero': [Change('horizon', 0.0)],
            'T negative': [Change('horizon', -rng.uniform(0.01, 10))],
            'T NaN': [Change('horizon', nan)],
            'T not a multiple of dt': [Change('horizon', (dt or 0.1) * 10.5)],
            'dt not dividing T': [Change('sample_time', T / 2.5 if dt else T * 0.3)],
            'dt negative': [Change('sample_time', -0.1)],
            'dt NaN': [Change('sample_time', math.nan)],
            'dt longer than T': [Change('sample_time', T * 2)],
            'w zero': [Change('event.w', [0.0] * n)],
            'w wrong size': [Change('event.w', _matrix(rng, n + 2, 1))],
            'threshold inf': [Change('event.threshold', nan)],
            'x0 wrong size': [Change('initial_state.x0', _matrix(rng, n + 1, 1))],
            'P0 not PSD': [Change('initial_state.P0', (-np.eye(n)).ravel().tolist())],
            'R not SPD': [Change('system.R', (-np.eye(m)).ravel().tolist())],
            'R wrong size': [Change('system.R', _spd(rng, m + 1))],
            'state_dim does not fit': [Change('system.state_dim', n + 1)],
            'state_dim negative': [Change('system.state_dim', -1, rclpy=True)],
            'state_dim too large': [Change('system.state_dim', 2001, rclpy=True)],
            'T is text': [Change('horizon', 'long')],
            'T is a boolean': [Change('horizon', True)],
            'A is text': [Change('system.A', ['0', '1', '0', '0'])],
            'state_dim is a double': [Change('system.state_dim', float(n))],
            'T unset': [Change('horizon', None)],
            'threshold unset': [Change('event.threshold', None)],
            'A unset': [Change('system.A', None)],
            'max_plan_steps zero': [Change('max_plan_steps', 0, rclpy=True)],
            'max_plan_steps is text': [Change('max_plan_steps', 'many', rclpy=True)],
            'diagnostics_period read-only': [Change('diagnostics_period', 2.0, rclpy=True)],
            'frame_id is a number': [Change('frame_id', 3, rclpy=True)],
            'validate_seed negative': [Change('validate_seed', -1, rclpy=True)],
            'undeclared parameter': [Change('system.C', [1.0], rclpy=True)],
            'valid x0 with NaN Sigma': [Change('initial_state.x0', _matrix(rng, n, 1)),
                                        Change('system.Sigma', [math.nan] * (n * n))],
            'valid Sigma with T <= 0': [Change('system.Sigma', _spd(rng, n)),
                                        Change('horizon', -1.0)],
            'valid node parameter with bad w': [Change('max_plan_steps', 7),
                                                Change('event.w', [0.0] * n)],
            'valid w with read-only': [Change('event.w', _matrix(rng, n, 1)),
                                       Change('diagnostics_period', 5.0, rclpy=True)],
            'new size, one part missing': [Change('system.state_dim', n + 1),
                                           Change('system.A', _matrix(rng, n + 1, n + 1)),
                                           Change('system.Sigma', _spd(rng, n + 1))],
        }
        return faults


# -- the oracle of an update -----------------------------------------------------------------

@dataclass
class Outcome:
    """Expected outcome of one parameter set: accepted, or refused (``field``: the model's)."""

    accepted: bool
    field: str = None
    rclpy: bool = False
    error: object = None
    by: str = 'engine'

    @property
    def kind(self):
        """Return 'accepted', or who refuses: 'rclpy', 'type' (the node's check), 'engine'."""
        return 'accepted' if self.accepted else ('rclpy' if self.rclpy else self.by)


def _plain_value(spec, change):
    """Return the value the node validates, or raise ModelError naming the parameter."""
    from qeelgs_ros.engine import ModelError
    value = change.value
    if spec.kind in ('double_array', 'string_array') and (value is None or value == []):
        return []  # an unset or empty array parameter means "not given" (the node's rule)
    if spec.kind == 'string_array' and isinstance(value, list) and all(
            type(v) is str for v in value):
        return list(value)
    if spec.kind == 'int' and type(value) is int:
        return value
    if spec.kind == 'double' and type(value) in (int, float):
        return float(value)
    if spec.kind == 'double_array' and isinstance(value, list) and all(
            type(v) in (int, float) for v in value):
        if value and len({type(v) for v in value}) > 1:
            raise ModelError(spec.name, 'mixed types')  # rclpy cannot send them
        return [float(v) for v in value]
    raise ModelError(spec.name, 'wrong type or unset')


def expect_set(state, changes):
    """
    Return (:class:`Outcome`, new :class:`State`) of setting ``changes`` at once.

    rclpy-level faults first, then the node's type check, then the engine:
    ``model_from_parameters`` and ``solver_for`` (which warms the Gramians).
    """
    from qeelgs_ros.engine import ModelError, solver_for
    from qeelgs_ros.params import model_from_parameters
    specs = model_specs()
    if any(change.rclpy for change in changes):
        return Outcome(False, rclpy=True), state
    new = state.copy()
    model_changes = {}
    try:
        for change in changes:
            if change.name in specs:
                model_changes[change.name] = _plain_value(specs[change.name], change)
            else:
                new.node[change.name] = change.value
    except ModelError as error:
        return Outcome(False, field=error.field, by='type'), state
    try:
        if model_changes:
            new.model.update(model_changes)
            solver_for(model_from_parameters(new.model))
    except ModelError as error:
        return Outcome(False, field=error.field, error=error), state
    return Outcome(True), new


def model_of(state):
    """Return the engine's model of a :class:`State`."""
    from qeelgs_ros.params import model_from_parameters
    return model_from_parameters(state.model)


# -- talking to the node ---------------------------------------------------------------------

def send(ros_client, update, timeout):
    """Send an update; return the list of SetParametersResult (one when atomic), or None."""
    from rcl_interfaces.srv import SetParameters, SetParametersAtomically
    parameters = [change.parameter().to_parameter_msg() for change in update.changes]
    if update.atomic:
        request = SetParametersAtomically.Request(parameters=parameters)
        response, _ = fuzz.call(ros_client, SetParametersAtomically, 'set_parameters_atomically',
                                request, timeout)
        return None if response is None else [response.result]
    request = SetParameters.Request(parameters=parameters)
    response, _ = fuzz.call(ros_client, SetParameters, 'set_parameters', request, timeout)
    return None if response is None else list(response.results)


def get_parameters(ros_client, names, timeout):
    """``~/get_parameters``; return {name: plain value} or None when lost."""
    from rcl_interfaces.msg import Parameter as ParameterMsg
    from rcl_interfaces.srv import GetParameters
    from rclpy.parameter import Parameter
    response, _ = fuzz.call(ros_client, GetParameters, 'get_parameters',
                            GetParameters.Request(names=list(names)), timeout)
    if response is None:
        return None
    out = {}
    for name, value in zip(names, response.values):
        plain = Parameter.from_parameter_msg(ParameterMsg(name=name, value=value)).value
        if isinstance(plain, (list, tuple)) or hasattr(plain, 'tolist'):
            plain = [float(v) for v in plain]
        out[name] = plain
    return out


def probe_cases(state, rng):
    """Return the probes after an update (one with an explicit ``w`` of the current size)."""
    n = dims(state.model)[0]
    return fuzz.probe_cases() + [
        fuzz.Case('energy', {'p1': 0.8, 'w': [rng.gauss(0, 1) for _ in range(n)]})]


def check_probes(ros_client, state, rng, timeout):
    """Probe the node; return the failure texts (empty when every answer is the engine's)."""
    oracle = fuzz.Oracle(model_of(state), max_plan_steps=state.node['max_plan_steps'])
    failures = []
    for case in probe_cases(state, rng):
        response, _ = fuzz.call(ros_client, fuzz.request_type(case.service),
                                fuzz.SERVICES[case.service], fuzz.build_request(case), timeout)
        if response is None:
            failures.append(f'probe lost: {case.describe()}')
            continue
        verdict = fuzz.judge(case, response, oracle.expect(case))
        if not verdict.ok:
            failures.append(f'probe {case.describe()}: {verdict.kind}: {verdict.detail}')
        elif case.service == 'plan' and response.success:
            frame = response.trajectory.header.frame_id
            if frame != state.node['frame_id']:
                failures.append(f'plan frame_id {frame!r}, want {state.node["frame_id"]!r}')
    return failures


def check_values(ros_client, state, timeout):
    """Compare ``~/get_parameters`` with the expected state; return the failure texts."""
    expected = dict(state.model, **state.node)
    got = get_parameters(ros_client, list(expected), timeout)
    if got is None:
        return ['get_parameters lost']
    failures = []
    for name, want in expected.items():
        value = got[name]
        if isinstance(want, list):
            same = len(value) == len(want) and all(fuzz.same_number(a, b, 0.0)[0]
                                                   for a, b in zip(value, want))
        elif isinstance(want, float):
            same = isinstance(value, float) and fuzz.same_number(value, want, 0.0)[0]
        else:
            same = value == want and type(value) is type(want)
        if not same:
            failures.append(f'parameter {name} = {value!r:.80}, want {want!r:.80}')
    return failures


def judge_result(outcome, result, change_names):
    """Return a failure text when a SetParametersResult does not match the expected outcome."""
    if outcome.accepted:
        if not result.successful:
            return f'refused ({result.reason!r:.200}), but the engine accepts it'
        return None
    if result.successful:
        return f'accepted, but it must be refused ({outcome.error or "rclpy"})'
    if not result.reason:
        return 'refused without a reason'
    if outcome.rclpy:
        return None
    if not result.reason.startswith(f'{outcome.field}: '):
        return f'reason {result.reason!r:.200} does not name {outcome.field!r}'
    return None


# -- the concurrent prober -------------------------------------------------------------------

class Timeline:
    """Model versions with the window in which each took effect (thread-safe)."""

    def __init__(self, state):
        self._lock = threading.Lock()
        self.versions = [(-math.inf, -math.inf, state.copy())]

    def add(self, sent, done, state):
        with self._lock:
            self.versions.append((sent, done, state.copy()))

    def allowed(self, sent, received):
        """Return the versions that may serve a request sent and answered at these times."""
        with self._lock:
            versions = list(self.versions)
        out = []
        for index, (set_sent, _, _) in enumerate(versions):
            if set_sent > received:
                break
            following = versions[index + 1] if index + 1 < len(versions) else None
            if following is None or following[1] >= sent:
                out.append(index)
        return out

    def state(self, index):
        with self._lock:
            return self.versions[index][2]


class Prober(threading.Thread):
    """Query min_energy and snr without pause, bounded by ``limit``; record the answers."""

    def __init__(self, ros_client, timeout, limit=1_000_000):
        super().__init__(daemon=True)
        self.client = ros_client
        self.timeout = timeout
        self.limit = limit
        self.stop_event = threading.Event()
        self.records = []
        self.lost = 0
        self.cases = [fuzz.Case('energy', {'p1': 0.9}), fuzz.Case('snr', {}),
                      fuzz.Case('probability', {'energy': 0.5})]

    def run(self):
        count = 0
        while not self.stop_event.is_set() and count < self.limit:
            case = self.cases[count % len(self.cases)]
            count += 1
            sent = time.monotonic()
            response, _ = fuzz.call(self.client, fuzz.request_type(case.service),
                                    fuzz.SERVICES[case.service], fuzz.build_request(case),
                                    self.timeout)
            received = time.monotonic()
            if response is None:
                self.lost += 1
                continue
            self.records.append((sent, received, case, response))


def check_prober(prober, timeline):
    """Judge every recorded answer against the allowed versions; return (counts, failures)."""
    counts, failures = Counter(), []
    oracles = {}
    for sent, received, case, response in prober.records:
        allowed = timeline.allowed(sent, received)
        matched = False
        for index in allowed:
            if index not in oracles:
                state = timeline.state(index)
                oracles[index] = fuzz.Oracle(model_of(state),
                                             max_plan_steps=state.node['max_plan_steps'])
            if fuzz.judge(case, response, oracles[index].expect(case)).ok:
                matched = True
                break
        counts['answers'] += 1
        counts['while an update was being applied'] += len(allowed) > 1
        if not matched:
            counts['mixed or stale'] += 1
            if len(failures) < 10:
                failures.append(f'concurrent {case.describe()} matches none of the versions '
                                f'{allowed}: success={response.success} '
                                f'{response.message!r:.120}')
    return counts, failures


# -- the run ---------------------------------------------------------------------------------

class Tally:
    """Counters of a run and the first failures."""

    def __init__(self):
        self.counts = Counter()
        self.labels = Counter()
        self.failures = []
        self.reworded = []

    def fail(self, where, text):
        self.counts['failures'] += 1
        if len(self.failures) < 30:
            self.failures.append(f'{where}: {text}')


def run_sequence(ros_client, index, seed, length, state, bases, tally, timeout, timeline=None):
    """
    Run one sequence (a reset, then ``length`` updates); return the final :class:`State`.

    ``state`` is what the node holds before; ``timeline`` records the accepted models.
    """
    rng = random.Random(f'{seed}-{index}')
    generator = UpdateGenerator(rng, bases)
    updates = [generator.reset()]
    for position in range(length):
        updates.append(None)  # drawn from the state reached so far
    for position, update in enumerate(updates):
        if update is None:
            update = generator.update(state)
        where = f'sequence {index} update {position}'
        steps = [update.changes] if update.atomic else [[c] for c in update.changes]
        outcomes = []
        for changes in steps:
            outcome, state_after = expect_set(state, changes)
            outcomes.append((outcome, state_after))
            state = state_after
        sent = time.monotonic()
        results = send(ros_client, update, timeout)
        done = time.monotonic()
        tally.counts['updates'] += 1
        tally.counts['parameter sets'] += len(steps)
        tally.labels[update.label] += 1
        if results is None or len(results) != len(outcomes):
            tally.fail(where, f'no (complete) answer to {update.describe()}')
            tally.counts['lost'] += 1
            continue
        for (outcome, state_after), result, changes in zip(outcomes, results, steps):
            tally.counts['accepted' if outcome.accepted else 'refused'] += 1
            tally.counts[f'outcome {outcome.kind}'] += 1
            if update.label.startswith('valid') and len(update.changes) == 1 and (
                    not outcome.accepted):
                tally.counts['valid-looking, refused by the engine'] += 1
            if outcome.accepted and timeline is not None and any(
                    c.name in model_specs() for c in changes):
                timeline.add(sent, done, state_after)
            problem = judge_result(outcome, result, [c.name for c in changes])
            if problem:
                tally.fail(where, f'{update.describe()}: {problem}')
            elif not outcome.accepted and outcome.error is not None:
                identical = result.reason == str(outcome.error)
                tally.counts['reason identical'] += identical
                if not identical and len(tally.reworded) < 5:
                    tally.reworded.append(f'node: {result.reason!r:.160}; engine: '
                                          f'{str(outcome.error)!r:.160}')
        for text in check_values(ros_client, state, timeout):
            tally.fail(where, f'after {update.describe()}: {text}')
        for text in check_probes(ros_client, state, rng, timeout):
            tally.fail(where, f'after {update.describe()}: {text}')
        tally.counts['probe rounds'] += 1
    return state


def run(args):
    """Start the node, run the sequences, print the summary; return the exit status."""
    domain = os.environ['ROS_DOMAIN_ID']
    from support.ros_harness import DRONE, NodeProcess, RosClient
    bases = base_parameters()
    node = NodeProcess(DRONE)
    tally = Tally()
    start = time.monotonic()
    prober_counts, prober_failures, prober_lost = Counter(), [], 0
    alive, code = False, None
    try:
        with RosClient('parameter_faults_client') as client, \
                RosClient('parameter_faults_prober') as other:
            if not (fuzz.wait_services(client, args.timeout)
                    and fuzz.wait_services(other, args.timeout)):
                print('the node did not come up:\n' + node.stderr(), file=sys.stderr)
                return 1
            state = State(bases['drone_altitude.yaml'])
            timeline = Timeline(state)
            prober = Prober(other, args.timeout)
            prober.start()
            indices = [args.only] if args.only is not None else range(args.sequences)
            deadline = start + args.max_seconds
            for index in indices:
                if time.monotonic() > deadline:
                    print(f'stopped before sequence {index}: --max-seconds reached')
                    break
                state = run_sequence(client, index, args.seed, args.length, state, bases, tally,
                                     args.timeout, timeline)
                tally.counts['sequences'] += 1
            prober.stop_event.set()
            prober.join(2 * args.timeout)
            prober_counts, prober_failures = check_prober(prober, timeline)
            prober_lost = prober.lost
            alive = node.alive
    finally:
        code = node.stop() if node.alive else node.process.returncode
        alarms = fuzz.log_alarms(node.stderr())
        node.cleanup()
    elapsed = time.monotonic() - start
    print(summary(args, domain, tally, prober_counts, prober_failures, prober_lost, alive, code,
                  alarms, elapsed))
    bad = (tally.counts['failures'] or prober_counts['mixed or stale'] or prober_lost
           or not alive or code or alarms)
    return 1 if bad else 0


def summary(args, domain, tally, prober_counts, prober_failures, prober_lost, alive, code,
            alarms, elapsed):
    """Return the printed summary of a run."""
    c = tally.counts
    lines = [f'parameter_faults: seed {args.seed}, {c["sequences"]} sequences of 1 reset + '
             f'{args.length} updates, ROS_DOMAIN_ID {domain}, {elapsed:.1f} s wall']
    lines.append(f'  updates: {c["updates"]} ({c["parameter sets"]} parameter sets: '
                 f'{c["accepted"]} accepted, {c["refused"]} refused)')
    lines.append(f'    refused by rclpy (read-only, undeclared, static type, range): '
                 f'{c["outcome rclpy"]}; by the node\'s type check: {c["outcome type"]}; '
                 f'by the engine (model or Gramians): {c["outcome engine"]}, '
                 f'{c["reason identical"]} of them in the engine\'s exact words')
    for text in tally.reworded:
        lines.append(f'      worded differently: {text}')
    lines.append(f'    random "valid" changes that the engine refuses (e.g. Gramians overflow): '
                 f'{c["valid-looking, refused by the engine"]}')
    lines.append(f'    after each update: {c["probe rounds"]} rounds of get_parameters + '
                 f'5 probes against the engine')
    lines.append(f'    failures (wrong outcome, reason, parameter value or answer; lost): '
                 f'{c["failures"]}')
    lines.append(f'  concurrent client: {prober_counts["answers"]} answers, '
                 f'{prober_counts["while an update was being applied"]} sent while an update '
                 f'was in flight, {prober_counts["mixed or stale"]} matching no allowed model, '
                 f'{prober_lost} lost')
    lines.append(f'  node still running: {alive}; exit code after SIGINT: {code}; log lines with '
                 f'{"/".join(fuzz.LOG_ALARMS)}: {len(alarms)}')
    top = ', '.join(f'{label} {count}' for label, count in sorted(tally.labels.items()))
    lines.append(f'  update kinds: {top}')
    for text in tally.failures + prober_failures:
        lines.append(f'    {text[:500]}')
    for line in alarms[:10]:
        lines.append(f'    log: {line[:300]}')
    return '\n'.join(lines)


def parser():
    """Return the parser of the long run's options."""
    return fuzz.run_parser(__doc__, 1800.0, 'start no sequence', (
        ('--sequences', int, 300, 'number of sequences'),
        ('--length', int, 8, 'updates per sequence after its reset'),
        ('--only', int, None, 'run only this sequence (its updates depend on seed and index)')))
