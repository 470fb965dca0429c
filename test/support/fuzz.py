"""
Send the node's services random and hostile requests and check every answer against the engine.

The request generators, the oracle and the checks of the fuzz tests, and
their long run (:func:`run`, the ``slow`` test of
``test/robustness/test_fuzz_services.py``)::

    python tools/fuzz_services.py                       # 10,000 requests
    python tools/fuzz_services.py --requests 500 --seed 7

The run starts ``qeelgs_node`` on ``config/drone_altitude.yaml`` (or ``--config``; DDS
discovery on loopback, its own ``ROS_DOMAIN_ID``), then sends the four
services ``~/compute_min_energy``, ``~/compute_snr``, ``~/compute_probability``
and ``~/plan_trajectory`` requests built from hostile values: NaN, +-inf,
+-1e308, negative numbers, subnormals, p = 0, 1, 1 +- 1e-17 and its
neighbours, arrays of the wrong length, empty and of 10^6 elements, w = 0,
p1 and q1 both given (agreeing or not), unknown and odd mode strings.  Besides
them, about one ExecutePlan goal per 100 requests is built the same way, and a few
hundred hostile ``~/state`` messages are sent at the end.

Every answer is checked against the engine, run in this process on the same
model (the oracle, :class:`Oracle`): the request is mapped the way the node
documents it (0 or empty: the configured value; the length of ``w`` is checked
before anything else), then the engine answers, with the node's
``max_plan_steps`` (its refusal of longer plans is the node's).  A correct answer is

* the engine's result: ``success: true``, the message ``ok`` (or the
  engine's reason), and every response field equal to the result field of the
  same name, bit for bit or within a relative 1e-12; or
* a refusal: ``success: false`` with a message naming the field of the
  engine's ``ModelError`` (``field: reason``).

Anything else is wrong: a value that differs, an answer where the engine
refuses, a refusal where it answers, a refusal naming another field, an
``internal error``.  A request with no answer within ``--timeout`` seconds is
lost; a node process that exits is a crash (it is restarted and the run goes
on).  The exit status is 1 when anything was wrong, lost or crashed, or when
the node's log holds a traceback or an internal error; else 0.
"""

import argparse
import array
from collections import Counter
from dataclasses import dataclass
import math
import os
import random
import sys
import time

import numpy as np

from support.paths import ROOT

#: Services under test: short name -> (ROS name under the node, service type name).
SERVICES = {
    'energy': 'compute_min_energy',
    'snr': 'compute_snr',
    'probability': 'compute_probability',
    'plan': 'plan_trajectory',
}
#: Relative tolerance of a value that is not bit-identical to the engine's.
RTOL = 1e-12
#: The node's default ``max_plan_steps`` (the solver's limit on plans).
MAX_PLAN_STEPS = 1_000_000
#: Words in the node's log that mean something went wrong inside it.
LOG_ALARMS = ('Traceback', 'internal error', 'terminate called', 'Segmentation fault')

_NEXT_BELOW_ONE = math.nextafter(1.0, 0.0)
_NEXT_ABOVE_ONE = math.nextafter(1.0, 2.0)
#: Scalars that break careless code; 1 + 1e-17 and 1 - 1e-17 round to exactly 1.0.
HOSTILE_FLOATS = (
    0.0, -0.0, math.nan, -math.nan, math.inf, -math.inf, 1.0, -1.0, 1.0 + 1e-17, 1.0 - 1e-17,
    _NEXT_BELOW_ONE, _NEXT_ABOVE_ONE, 0.5, 1e-17, 1e-300, 5e-324, -5e-324, 2.2250738585072014e-308,
    1e308, -1e308, 1.7976931348623157e308, 1e17, 2.0, 0.9, 0.1, 1e-9, 1.0 - 1e-9, 0.7, -0.3, 3.0,
    1e-6, 1e4, 1e11, 1e13, 0.3, 0.05,
)
#: Plan modes, valid and not.
MODES = ('', 'zoh', 'discrete', 'ZOH', 'Discrete', ' zoh', 'zoh ', 'continuous', 'bang-bang',
         'z\u00f6h', '\u2603', 'x' * 10_000, 'discrete\t', '0', 'None', 'zoh,discrete')
#: Lengths of a request's ``w`` besides the state dimension.
ODD_LENGTHS = (1, 3, 4, 17)
#: Length of the oversized arrays.
HUGE_LENGTH = 10 ** 6


def run_parser(description, max_seconds, stop, options=()):
    """
    Return a parser of a long run's options: seed, timeout, time bound and ``options``.

    ``description`` is the run's module docstring (its first line is used);
    ``stop`` says what the time bound stops (e.g. 'stop sending').  Each
    option is ``(flag, type, default, help)``: type None makes a switch, help
    None a hidden option; a shown default is appended to the help.
    """
    parser = argparse.ArgumentParser(description=description.strip().split('\n\n')[0])
    for flag, kind, default, text in (
            ('--seed', int, 1, 'seed of the random requests'),
            ('--timeout', float, 30.0, 'seconds after which an unanswered request is lost'),
            ('--max-seconds', float, max_seconds, f'{stop} after this many seconds'),
            *options):
        shown = argparse.SUPPRESS if text is None else text
        if kind is None:
            parser.add_argument(flag, action='store_true', help=shown)
            continue
        if text is not None and default is not None:
            shown = f'{text} (default {default:g})'.replace('%', '%%')
        parser.add_argument(flag, type=kind, default=default, help=shown)
    return parser


# -- requests ------------------------------------------------------------------------------

@dataclass
class Case:
    """One request: the service's short name and the request fields (numbers, arrays, text)."""

    service: str
    fields: dict

    def describe(self, limit=300):
        """Return a short, reproducible text of the request (large arrays summarized)."""
        parts = []
        for name, value in self.fields.items():
            if isinstance(value, np.ndarray) or isinstance(value, (list, tuple)):
                values = np.asarray(value, dtype=float)
                if values.size > 6:
                    text = f'<{values.size} x {values.flat[0]!r}>'
                else:
                    text = repr([float(x) for x in values])
            elif isinstance(value, str) and len(value) > 20:
                text = repr(value[:12] + '...') + f'({len(value)} chars)'
            else:
                text = repr(value)
            parts.append(f'{name}={text}')
        text = f'{self.service}({", ".join(parts)})'
        return text if len(text) <= limit else text[:limit - 3] + '...'


def _double_array(values):
    out = array.array('d')
    out.frombytes(np.ascontiguousarray(values, dtype=float).tobytes())
    return out


def request_type(service):
    """Return the ROS service type of a short service name."""
    from qeelgs_interfaces.srv import (ComputeMinEnergy, ComputeProbability, ComputeSnr,
                                       PlanTrajectory)
    return {'energy': ComputeMinEnergy, 'snr': ComputeSnr, 'probability': ComputeProbability,
            'plan': PlanTrajectory}[service]


def build_request(case):
    """Return the ROS request of a :class:`Case` (arrays as ``array('d')``, fast for 10^6)."""
    request = request_type(case.service).Request()
    for name, value in case.fields.items():
        if name == 'w':
            value = _double_array(value)
        setattr(request, name, value)
    return request


class Generator:
    """
    Random requests for a model with ``state_dim`` states, from plausible to hostile.

    45 % of the requests are plausible throughout (valid values, so that
    answers are checked), 35 % have one hostile field among plausible ones,
    and 20 % draw every field from the hostile pools.  A field may also be
    left at its default.  ``w`` is empty, of the right length (random, hostile
    or zero entries, extreme scales), of a wrong length, or of 10^6 elements
    (a share ``huge_rate`` of the hostile arrays).
    """

    FIELDS = {
        'energy': ('p1', 'q1', 'p0', 'q0', 'w', 'horizon'),
        'snr': ('w', 'horizon'),
        'probability': ('energy', 'p0', 'q0', 'w', 'horizon'),
        'plan': ('p1', 'q1', 'p0', 'q0', 'w', 'horizon', 'sample_time', 'mode', 'publish'),
    }

    def __init__(self, rng, state_dim, huge_rate=0.02):
        self.rng = rng
        self.n = state_dim
        self.huge_rate = huge_rate

    def case(self, service=None):
        """Return one random :class:`Case` (a random service unless ``service`` is given)."""
        rng = self.rng
        service = service or rng.choice(tuple(self.FIELDS))
        names = [name for name in self.FIELDS[service]
                 if name in ('mode', 'publish') or rng.random() < 0.6]
        level = rng.random()
        if level < 0.45:
            hostile = set()
        elif level < 0.8:
            hostile = {rng.choice(names)} if names else set()
        else:
            hostile = set(names)
        fields = {name: self.value(name, name in hostile) for name in names}
        if service in ('energy', 'plan') and 'p1' not in fields and 'q1' not in fields:
            if rng.random() < 0.8:  # mostly give a target, so that answers are exercised
                fields['p1'] = self.value('p1', 'p1' in hostile)
        for p, q in (('p1', 'q1'), ('p0', 'q0')):
            if p in fields and q in fields and not {p, q} & hostile:
                if rng.random() < 0.7:  # plausible: one of the two, or both agreeing
                    del fields[q]
                else:
                    fields[q] = 1.0 - fields[p]
        return Case(service, fields)

    def probability(self, hostile):
        """Return a probability: hostile, random in (0, 1), or deep in either tail."""
        rng = self.rng
        if hostile:
            return rng.choice(HOSTILE_FLOATS) if rng.random() < 0.7 else self.scalar(-320, 3)
        roll = rng.random()
        if roll < 0.7:
            return rng.random() or 0.5
        tail = 10.0 ** rng.uniform(-300.0, -1.0)
        return tail if roll < 0.9 else 1.0 - tail

    def scalar(self, low=-3.0, high=3.0):
        """Return a number: hostile, or a log-uniform magnitude of either sign."""
        rng = self.rng
        if rng.random() < 0.5:
            return rng.choice(HOSTILE_FLOATS)
        magnitude = 10.0 ** rng.uniform(low, min(high, 308.0))
        return magnitude if rng.random() < 0.8 else -magnitude

    def horizon(self, hostile):
        rng = self.rng
        if hostile:
            return self.scalar(-8.0, 14.0)
        if rng.random() < 0.6:
            return round(rng.uniform(0.1, 5.0), 1)  # multiples of the configured dt 0.1
        return rng.uniform(0.01, 10.0)

    def sample_time(self, hostile):
        rng = self.rng
        if hostile:
            return rng.choice((1e-6, 1e-7, 1e-9, 0.3, 0.07)) if rng.random() < 0.3 else (
                self.scalar(-9.0, 2.0))
        return rng.choice((0.1, 0.05, 0.01, 0.02, 0.2, 0.5, 1e-3))

    def vector(self, hostile):
        rng = self.rng
        if not hostile:
            if rng.random() < 0.2:
                return np.zeros(0)
            return np.array([rng.gauss(0.0, 1.0) for _ in range(self.n)])
        roll = rng.random()
        if roll < self.huge_rate:
            fill = rng.choice((1.0, 0.0, math.nan))
            return np.full(HUGE_LENGTH, fill)
        if roll < 0.3:
            length = rng.choice(ODD_LENGTHS)
            return np.array([rng.gauss(0.0, 1.0) for _ in range(length)])
        if roll < 0.45:
            return np.zeros(self.n)
        if roll < 0.7:
            return np.array([rng.choice(HOSTILE_FLOATS) for _ in range(self.n)])
        scale = 10.0 ** rng.choice((-300.0, -200.0, -155.0, -150.0, 150.0, 155.0, 200.0, 300.0))
        return np.array([rng.gauss(0.0, 1.0) * scale for _ in range(self.n)])

    def value(self, name, hostile=True):
        """Return a random value of one request field (hostile pools when ``hostile``)."""
        rng = self.rng
        if name in ('p1', 'q1', 'p0', 'q0'):
            return self.probability(hostile)
        if name == 'energy':
            return self.scalar(-320.0, 308.0) if hostile else 10.0 ** rng.uniform(-3.0, 3.0)
        if name == 'horizon':
            return self.horizon(hostile)
        if name == 'sample_time':
            return self.sample_time(hostile)
        if name == 'w':
            return self.vector(hostile)
        if name == 'mode':
            return rng.choice(MODES) if hostile else rng.choice(('', 'zoh', 'discrete'))
        if name == 'publish':
            return rng.random() < 0.2
        raise KeyError(name)


# -- the oracle ----------------------------------------------------------------------------

@dataclass
class Expectation:
    """What the node must answer: the engine's ``result``, or a refusal naming ``field``."""

    result: object = None
    error: object = None
    crash: object = None

    @property
    def field(self):
        return None if self.error is None else self.error.field


def _given(value):
    value = float(value)
    return None if value == 0.0 else value


class Oracle:
    """
    The engine in this process, on the node's model: the expected answer of each request.

    Parameters
    ----------
    model : qeelgs_ros.engine.Model
        The model the node serves.
    max_plan_steps : int
        The node's ``max_plan_steps``.

    """

    def __init__(self, model, max_plan_steps=MAX_PLAN_STEPS):
        from qeelgs_ros.engine import Solver
        self.model = model
        self.solver = Solver(model, max_plan_steps=max_plan_steps)
        self.max_plan_steps = max_plan_steps

    def expect(self, case):
        """Return the :class:`Expectation` of a :class:`Case`."""
        from qeelgs_ros.engine import ModelError
        try:
            return Expectation(result=self._answer(case))
        except ModelError as error:
            return Expectation(error=error)
        except Exception as error:  # noqa: B902 - an engine crash is a finding, not a stop
            return Expectation(crash=error)

    def _w(self, values):
        from qeelgs_ros.engine.model import as_vector
        values = np.asarray(values, dtype=float) if values is not None else np.zeros(0)
        if values.size == 0:
            return None
        if values.size != self.model.state_dim:
            as_vector('w', values, length=self.model.state_dim)  # raises the length error
        return values

    def _answer(self, case):
        f = case.fields
        solver = self.solver
        w = self._w(f.get('w'))
        horizon = _given(f.get('horizon', 0.0))
        if case.service == 'snr':
            return solver.snr(w=w, horizon=horizon)
        p0, q0 = _given(f.get('p0', 0.0)), _given(f.get('q0', 0.0))
        if case.service == 'probability':
            return solver.probability_at_energy(float(f.get('energy', 0.0)), p0=p0, q0=q0, w=w,
                                                horizon=horizon)
        p1, q1 = _given(f.get('p1', 0.0)), _given(f.get('q1', 0.0))
        if case.service == 'energy':
            return solver.min_energy(p1=p1, q1=q1, p0=p0, q0=q0, w=w, horizon=horizon)
        sample_time = _given(f.get('sample_time', 0.0))
        return solver.plan(p1=p1, q1=q1, p0=p0, q0=q0, w=w, horizon=horizon,
                           sample_time=sample_time, mode=f.get('mode') or 'zoh')


# -- comparing an answer with the engine ---------------------------------------------------

@dataclass
class Verdict:
    """Outcome of one check: ``kind`` is 'answer', 'refusal' or a failure kind."""

    kind: str
    detail: str = ''
    exact: bool = True
    field: str = ''

    @property
    def ok(self):
        return self.kind in ('answer', 'refusal')


def same_number(got, want, rtol=RTOL):
    """Return (equal within rtol, bit-identical) for two floats; NaN equals NaN."""
    if got == want:
        return True, True
    if math.isnan(got) and math.isnan(want):
        return True, True
    if math.isfinite(got) and math.isfinite(want):
        return abs(got - want) <= rtol * max(abs(got), abs(want)), False
    return False, False


def _expected_field(kind, value):
    if value is None:
        return math.nan if kind in ('double', 'float') else 0
    return value


def compare_fields(msg, result, skip=('success', 'message', 'header'), rtol=RTOL):
    """
    Compare every field of ``msg`` that ``result`` also has; return (mismatches, exact).

    ``mismatches`` lists ``name: got ... want ...`` texts; ``exact`` says whether all
    compared numbers were bit-identical.  Arrays are compared flat, element by element.
    """
    mismatches, exact = [], True
    for name, kind in msg.get_fields_and_field_types().items():
        if name in skip or not hasattr(result, name):
            continue
        got, want = getattr(msg, name), getattr(result, name)
        want = _expected_field(kind, want)
        if kind.startswith('sequence<double') or isinstance(want, (np.ndarray, list, tuple)):
            got_a = np.asarray(got, dtype=float).ravel()
            want_a = np.asarray(want, dtype=float).ravel()
            if got_a.shape != want_a.shape:
                mismatches.append(f'{name}: {got_a.size} numbers, want {want_a.size}')
                continue
            for index, (a, b) in enumerate(zip(got_a.tolist(), want_a.tolist())):
                equal, bits = same_number(a, b, rtol)
                exact &= bits
                if not equal:
                    mismatches.append(f'{name}[{index}]: got {a!r}, want {b!r}')
                    break
        elif isinstance(want, float) or kind in ('double', 'float'):
            equal, bits = same_number(float(got), float(want), rtol)
            exact &= bits
            if not equal:
                mismatches.append(f'{name}: got {float(got)!r}, want {float(want)!r}')
        elif got != want:
            mismatches.append(f'{name}: got {got!r}, want {want!r}')
    return mismatches, exact


def judge(case, response, expectation):
    """Return the :class:`Verdict` of a node ``response`` to ``case``."""
    if expectation.crash is not None:
        error = expectation.crash
        return Verdict('engine-crash', f'the engine raised {type(error).__name__}: {error}; '
                       f'the node said success={response.success} {response.message!r:.200}')
    message = response.message
    if message.startswith('internal error'):
        return Verdict('internal', message[:300])
    if expectation.error is not None:
        field = expectation.error.field
        if response.success:
            return Verdict('wrong', f'answered, but the engine refuses: {expectation.error}')
        if not message.startswith(f'{field}: ') or len(message) <= len(field) + 2:
            return Verdict('wrong', f'refusal {message!r:.200} does not name the field '
                           f'{field!r} (engine: {expectation.error})')
        return Verdict('refusal', field=field, exact=message == str(expectation.error))
    result = expectation.result
    if not response.success:
        return Verdict('wrong', f'refused {message!r:.200}, but the engine answers')
    want_message = getattr(result, 'reason', '') or 'ok'
    if message != want_message:
        return Verdict('wrong', f'message {message!r:.120}, want {want_message!r:.120}')
    msg = response.trajectory if case.service == 'plan' else response
    mismatches, exact = compare_fields(msg, result)
    if mismatches:
        return Verdict('wrong', '; '.join(mismatches[:4]))
    return Verdict('answer', exact=exact)


# -- talking to the node -------------------------------------------------------------------

def service_client(ros_client, srv_type, name, depth=None):
    """
    Return a (cached) service client of ``ros_client``'s node.

    ``depth`` None: the default service QoS (reliable, keep last 10); else keep
    last ``depth`` for the client's request writer and response reader.
    """
    if depth is None:
        return ros_client.client(srv_type, name)
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    cache = ros_client.__dict__.setdefault('_deep_clients', {})
    key = (srv_type, name, depth)
    if key not in cache:
        full = name if name.startswith('/') else f'{ros_client.target}/{name}'
        cache[key] = ros_client.node.create_client(
            srv_type, full, qos_profile=QoSProfile(depth=depth,
                                                   reliability=ReliabilityPolicy.RELIABLE))
    return cache[key]


def call(ros_client, srv_type, name, request, timeout, depth=None):
    """
    ``call_async`` and a bounded wait; return (response or None when lost, seconds).

    The request is sent once the service is matched (or ``timeout`` is spent).  A request
    without an answer is removed from the client's pending table.
    """
    from support.ros_harness import wait_future
    client = service_client(ros_client, srv_type, name, depth)
    if not client.service_is_ready():
        client.wait_for_service(timeout_sec=timeout)
    start = time.perf_counter()
    future = client.call_async(request)
    try:
        response = wait_future(future, timeout)
    except TimeoutError:
        client.remove_pending_request(future)
        return None, time.perf_counter() - start
    return response, time.perf_counter() - start


def wait_services(ros_client, timeout=30.0):
    """Wait until the four services are matched; return whether they are."""
    return all(ros_client.wait_for_service(request_type(service), name, timeout)
               for service, name in SERVICES.items())


class Tally:
    """Counters of a fuzz run and the first failures (with their requests)."""

    def __init__(self, keep=20):
        self.kinds = Counter()
        self.by_service = Counter()
        self.inexact = 0
        self.inexact_cases = []
        self.reworded = 0
        self.refused_fields = Counter()
        self.failures = []
        self.latencies = []
        self.keep = keep

    def add(self, case, verdict, seconds=None):
        self.kinds[verdict.kind] += 1
        self.by_service[case.service] += 1
        if verdict.kind == 'refusal':
            self.refused_fields[verdict.field] += 1
            self.reworded += not verdict.exact
        elif verdict.ok and not verdict.exact:
            self.inexact += 1
            if len(self.inexact_cases) < 5:
                self.inexact_cases.append(case.describe())
        if not verdict.ok and len(self.failures) < self.keep:
            self.failures.append((case.describe(), verdict.kind, verdict.detail))
        if seconds is not None:
            self.latencies.append(seconds)

    @property
    def requests(self):
        return sum(self.kinds.values())

    @property
    def bad(self):
        return sum(count for kind, count in self.kinds.items()
                   if kind not in ('answer', 'refusal'))


def fuzz_once(ros_client, oracle, case, tally, timeout):
    """Send one request, judge the answer, count it; return the :class:`Verdict`."""
    srv_type = request_type(case.service)
    response, seconds = call(ros_client, srv_type, SERVICES[case.service], build_request(case),
                             timeout)
    if response is None:
        verdict = Verdict('lost', f'no answer within {timeout} s')
    else:
        verdict = judge(case, response, oracle.expect(case))
    tally.add(case, verdict, seconds)
    return verdict


# -- ExecutePlan goals ---------------------------------------------------------------------

def send_goal(ros_client, goal, feedback, timeout):
    """Send an ExecutePlan goal; return its goal handle, accepted or not."""
    from qeelgs_interfaces.action import ExecutePlan
    from support.ros_harness import wait_future
    client = ros_client.action(ExecutePlan, 'execute_plan')
    if not client.wait_for_server(timeout_sec=timeout):
        raise TimeoutError(f'action execute_plan not available within {timeout} s')
    return wait_future(client.send_goal_async(goal, feedback_callback=feedback), timeout)


def goal_of(case):
    """Return the ExecutePlan goal of a plan :class:`Case` (``publish`` dropped)."""
    from qeelgs_interfaces.action import ExecutePlan
    goal = ExecutePlan.Goal()
    for name, value in case.fields.items():
        if name == 'publish':
            continue
        setattr(goal, name, _double_array(value) if name == 'w' else value)
    return goal


def fuzz_goal(ros_client, oracle, case, timeout, short=0.5):
    """
    Send a plan :class:`Case` as an ExecutePlan goal; return the :class:`Verdict`.

    A refused plan must abort with the field in the message and nothing
    published.  A plan of at most ``short`` seconds must succeed with every
    step's feedback equal to the engine's rows; a longer one is checked on its
    first step, then canceled.
    """
    from action_msgs.msg import GoalStatus
    from support.ros_harness import Collector, wait_future
    expectation = oracle.expect(case)
    feedback = Collector()
    try:
        handle = send_goal(ros_client, goal_of(case), lambda msg: feedback(msg.feedback),
                           timeout)
    except TimeoutError as error:
        return Verdict('lost', f'goal: {error}')
    if not handle.accepted:
        # Refused at goal time (the node logs the field and the reason): right only for a
        # request the engine refuses.
        if expectation.error is None:
            return Verdict('wrong', 'goal rejected, want it executed')
        return Verdict('refusal', field=expectation.field, exact=False)
    result_future = handle.get_result_async()
    if expectation.crash is not None:
        wait_future(result_future, timeout)
        return Verdict('engine-crash', f'{type(expectation.crash).__name__}: '
                                       f'{expectation.crash}')
    if expectation.error is not None:
        try:
            outcome = wait_future(result_future, timeout)
        except TimeoutError:
            return Verdict('lost', 'no goal result')
        field = expectation.field
        message = outcome.result.message
        if outcome.status != GoalStatus.STATUS_ABORTED or outcome.result.success:
            return Verdict('wrong', f'goal status {outcome.status}, want aborted '
                                    f'({expectation.error})')
        if not message.startswith(f'{field}: ') or outcome.result.steps_published:
            return Verdict('wrong', f'abort message {message!r:.200}, want field {field!r}')
        return Verdict('refusal', field=field, exact=message == str(expectation.error))
    plan = expectation.result
    duration = plan.steps * plan.sample_time
    if duration > short:
        if not feedback.wait_count(1, timeout):
            wait_future(handle.cancel_goal_async(), timeout)
            return Verdict('lost', 'no feedback of step 0')
        wait_future(handle.cancel_goal_async(), timeout)
    try:
        outcome = wait_future(result_future, timeout + duration)
    except TimeoutError:
        return Verdict('lost', 'no goal result')
    rows = [list(f.command) for f in feedback.snapshot()]
    steps = [f.step for f in feedback.snapshot()]
    want = np.asarray(plan.u, dtype=float)
    published = outcome.result.steps_published
    if duration <= short:
        if outcome.status != GoalStatus.STATUS_SUCCEEDED or published != plan.steps:
            return Verdict('wrong', f'goal status {outcome.status}, {published} of '
                                    f'{plan.steps} steps: {outcome.result.message!r:.200}')
        feedback.wait_count(plan.steps, timeout)
        rows = [list(f.command) for f in feedback.snapshot()]
        steps = [f.step for f in feedback.snapshot()]
    elif outcome.status != GoalStatus.STATUS_CANCELED or not 1 <= published <= plan.steps:
        return Verdict('wrong', f'goal status {outcome.status} after cancel, {published} steps: '
                                f'{outcome.result.message!r:.200}')
    if steps != list(range(len(steps))) or not steps:
        return Verdict('wrong', f'feedback steps {steps[:10]}...')
    for k, row in zip(steps, rows):
        for got, expected in zip(row, want[k].tolist()):
            if not same_number(got, expected)[0]:
                return Verdict('wrong', f'step {k}: command {row}, want {want[k].tolist()}')
    return Verdict('answer')


# -- hostile state estimates ---------------------------------------------------------------

def wait_matched(publisher, timeout):
    """Wait until ``publisher`` has a subscriber (polling every 10 ms); return whether it has."""
    deadline = time.monotonic() + timeout
    while publisher.get_subscription_count() < 1:
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True


def hostile_states(rng, state_dim, count):
    """Yield ``count`` StateEstimate messages that the node must ignore."""
    from qeelgs_interfaces.msg import StateEstimate
    n = state_dim
    for index in range(count):
        roll = index % 6
        msg = StateEstimate()
        if roll == 0:
            msg.mean = _double_array([rng.gauss(0, 1) for _ in range(rng.choice((0, 1, 3, 5)))])
        elif roll == 1:
            mean = [rng.gauss(0, 1) for _ in range(n)]
            mean[rng.randrange(n)] = rng.choice((math.nan, math.inf, -math.inf))
            msg.mean = _double_array(mean)
        elif roll == 2:
            msg.mean = _double_array([0.0] * n)
            msg.covariance = _double_array([1.0] * rng.choice((1, n, n * n + 1)))
        elif roll == 3:
            msg.mean = _double_array([0.0] * n)
            msg.covariance = _double_array(np.diag([-1.0] + [1.0] * (n - 1)).ravel())
        elif roll == 4:
            msg.mean = _double_array([0.0] * n)
            cov = np.eye(n)
            cov[0, 1] = 5.0  # not symmetric
            msg.covariance = _double_array(cov.ravel())
        else:
            msg.mean = _double_array(np.full(HUGE_LENGTH if index % 60 == 5 else n + 1, 1.0))
        yield msg


# -- the run -------------------------------------------------------------------------------

def probe_cases():
    """Return a few fixed requests whose answers show which model the node serves."""
    return [Case('energy', {'p1': 0.9, 'p0': 0.7}), Case('snr', {}),
            Case('probability', {'energy': 1.0}), Case('plan', {'p1': 0.9})]


def log_alarms(text):
    """Return the lines of a node log that hold one of :data:`LOG_ALARMS`."""
    return [line for line in text.splitlines() if any(word in line for word in LOG_ALARMS)]


def percentile(values, q):
    """Return the nearest-rank q-th percentile of ``values`` (q in 0..100); NaN when empty."""
    if not values:
        return math.nan
    ordered = sorted(values)
    rank = max(1, math.ceil(q / 100.0 * len(ordered)))
    return ordered[rank - 1]


def run(args):
    """Start the node, fuzz it, print the summary; return the exit status (rclpy initialized)."""
    domain = os.environ['ROS_DOMAIN_ID']
    from support.ros_harness import DRONE, NodeProcess, RosClient
    from qeelgs_interfaces.msg import StateEstimate
    from qeelgs_ros.params import load_model
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    config = args.config or DRONE
    rng = random.Random(args.seed)
    model = load_model(config)
    oracle = Oracle(model)
    generator = Generator(rng, model.state_dim, huge_rate=args.huge_rate)
    node = NodeProcess(config)
    tally, goals = Tally(), Tally()
    crashes, logs = [], []
    states_sent, probes, alive = 0, Tally(), False
    start = time.monotonic()
    deadline = start + args.max_seconds
    try:
        with RosClient('fuzz_services_client') as client:
            if not wait_services(client):
                print('the node did not come up:\n' + node.stderr(), file=sys.stderr)
                return 1
            for index in range(args.requests):
                if time.monotonic() > deadline:
                    print(f'stopped after {index} requests: --max-seconds reached')
                    break
                if rng.random() < args.goal_rate:  # a goal, besides the service request
                    case = generator.case('plan')
                    verdict = fuzz_goal(client, oracle, case, args.timeout)
                    goals.add(case, verdict)
                    if verdict.kind == 'lost' and not node.alive:
                        break
                case = generator.case()
                verdict = fuzz_once(client, oracle, case, tally, args.timeout)
                if verdict.kind == 'lost' or (index % 100 == 99 and not node.alive):
                    if not node.alive:
                        crashes.append((index, case.describe(), node.process.returncode))
                        logs.append(node.stderr())
                        node.cleanup()
                        node = NodeProcess(config)
                        if len(crashes) > 5 or not wait_services(client):
                            break
            # Hostile state estimates: all must be ignored (the probes stay the same).
            publisher = client.node.create_publisher(
                StateEstimate, '/qeelgs/state',
                QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
            wait_matched(publisher, args.timeout)
            for msg in hostile_states(rng, model.state_dim, args.states):
                publisher.publish(msg)
                states_sent += 1
                time.sleep(0.002)
            time.sleep(0.5)
            for case in probe_cases():
                fuzz_once(client, oracle, case, probes, args.timeout)
            alive = node.alive
    finally:
        code = node.stop() if node.alive else node.process.returncode
        logs.append(node.stderr())
        node.cleanup()
    elapsed = time.monotonic() - start
    alarms = [line for text in logs for line in log_alarms(text)]
    print(summary(args, domain, tally, goals, probes, crashes, alarms, states_sent, alive, code,
                  elapsed))
    failed = (tally.bad or goals.bad or probes.bad or crashes or alarms or not alive or code)
    return 1 if failed else 0


def summary(args, domain, tally, goals, probes, crashes, alarms, states, alive, code, elapsed):
    """Return the printed summary of a run."""
    config = os.path.relpath(args.config, ROOT) if args.config else 'config/drone_altitude.yaml'
    lines = [f'fuzz_services: {config}, seed {args.seed}, ROS_DOMAIN_ID {domain}, '
             f'{elapsed:.1f} s wall']
    lines.append(f'  service requests: {tally.requests} '
                 f'({", ".join(f"{s} {c}" for s, c in sorted(tally.by_service.items()))})')
    lines.append(f'    correct answers: {tally.kinds["answer"]} '
                 f'({tally.inexact} within rel {RTOL:g}, the rest bit-identical)')
    for text in tally.inexact_cases:
        lines.append(f'      not bit-identical: {text}')
    lines.append(f'    correct refusals: {tally.kinds["refusal"]} ({tally.reworded} worded '
                 "differently from the engine's message, the rest identical)")
    top = ', '.join(f'{f} {c}' for f, c in tally.refused_fields.most_common(8))
    lines.append(f'      by field: {top}')
    lines.append(f'    wrong: {tally.kinds["wrong"]}, internal errors: {tally.kinds["internal"]}, '
                 f'engine crashes: {tally.kinds["engine-crash"]}, lost: {tally.kinds["lost"]}')
    lines.append(f'    latency (sequential, one request in flight): p50 '
                 f'{1e3 * percentile(tally.latencies, 50):.2f} ms, p99 '
                 f'{1e3 * percentile(tally.latencies, 99):.2f} ms, max '
                 f'{1e3 * max(tally.latencies or [math.nan]):.1f} ms')
    lines.append(f'  ExecutePlan goals: {goals.requests} (correct {goals.kinds["answer"]} '
                 f'streamed/canceled, {goals.kinds["refusal"]} aborted with the field); '
                 f'wrong {goals.kinds["wrong"]}, lost {goals.kinds["lost"]}')
    lines.append(f'  hostile ~/state messages: {states}; probes afterwards: '
                 f'{probes.kinds["answer"] + probes.kinds["refusal"]} of {probes.requests} '
                 'equal the engine on the configured model')
    lines.append(f'  node crashes: {len(crashes)}; still running at the end: {alive}; '
                 f'exit code after SIGINT: {code}; log lines with '
                 f'{"/".join(LOG_ALARMS)}: {len(alarms)}')
    for index, text, returncode in crashes:
        lines.append(f'    crash at request {index} (exit {returncode}): {text}')
    for text, kind, detail in tally.failures + goals.failures + probes.failures:
        lines.append(f'    {kind}: {text}\n        {detail}')
    for line in alarms[:10]:
        lines.append(f'    log: {line[:300]}')
    return '\n'.join(lines)


def parser():
    """Return the parser of the long run's options."""
    return run_parser(__doc__, 1800.0, 'stop sending', (
        ('--requests', int, 10_000, 'number of service requests'),
        ('--config', str, None, 'parameter file of the node (default config/drone_altitude.yaml)'),
        ('--goal-rate', float, 0.01, 'ExecutePlan goals per service request, sent besides them'),
        ('--huge-rate', float, 0.02, 'share of the hostile arrays with 10^6 elements'),
        ('--states', int, 300, 'hostile ~/state messages at the end')))
