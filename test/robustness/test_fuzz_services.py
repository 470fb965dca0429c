"""
Hostile requests to the node's services, each answer checked against the engine.

One node subprocess serves the module.  Hypothesis draws requests with NaN,
infinities, huge, tiny and negative numbers, probabilities at and around 0
and 1, arrays of the wrong length, empty and of 10^6 elements, zero ``w``,
both ``p1`` and ``q1``, and arbitrary mode strings.  Each answer must be the
engine's (bit for bit, or within a relative 1e-12) or a refusal naming the
field the engine names; the node must answer every request and stay up with
a clean log.  The checks are those of :mod:`support.fuzz`; the first tests
show that they catch a wrong answer.  The long run (``-m slow``, options in
``--fuzz-args``; ``tools/fuzz_services.py``) sends 10,000 requests.
"""

import math
import os
import time

from hypothesis import given, HealthCheck, settings, strategies as st
import numpy as np
import pytest
from qeelgs_interfaces.msg import StateEstimate
from qeelgs_interfaces.srv import ComputeMinEnergy, ComputeProbability, ComputeSnr
from qeelgs_ros.params import load_model
from rclpy.qos import QoSProfile, ReliabilityPolicy
from support import fuzz
from support.ros_harness import DRONE

pytestmark = pytest.mark.ros

N = 2  # the drone model's state dimension
TIMEOUT = 20.0
EXAMPLES = settings(max_examples=50, deadline=None, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


@pytest.fixture(scope='module')
def oracle():
    return fuzz.Oracle(load_model(DRONE))


def check(client, oracle, case):
    """Send ``case``, judge the answer; fail with the request and the reason."""
    tally = fuzz.Tally()
    verdict = fuzz.fuzz_once(client, oracle, case, tally, TIMEOUT)
    assert verdict.ok, f'{verdict.kind}: {case.describe()}\n{verdict.detail}'
    return verdict


# -- the checks can fail ----------------------------------------------------------------------

def test_judge_flags_a_value_off_by_more_than_1e_12(oracle):
    case = fuzz.Case('energy', {'p1': 0.9, 'p0': 0.7})
    expectation = oracle.expect(case)
    response = ComputeMinEnergy.Response(success=True, message='ok')
    for name in response.get_fields_and_field_types():
        value = getattr(expectation.result, name, None)
        if isinstance(value, (bool, float)):
            setattr(response, name, value)
    assert fuzz.judge(case, response, expectation).kind == 'answer'
    response.e_min *= 1.0 + 1e-11
    verdict = fuzz.judge(case, response, expectation)
    assert verdict.kind == 'wrong' and 'e_min' in verdict.detail
    response.e_min = expectation.result.e_min * (1.0 + 1e-13)
    verdict = fuzz.judge(case, response, expectation)
    assert verdict.kind == 'answer' and not verdict.exact


def test_judge_flags_answers_to_refused_requests_and_wrong_fields(oracle):
    case = fuzz.Case('snr', {'w': [math.nan, 1.0]})
    expectation = oracle.expect(case)
    assert expectation.field == 'w'
    refusal = ComputeSnr.Response(success=False, message=str(expectation.error))
    assert fuzz.judge(case, refusal, expectation).kind == 'refusal'
    for message in ('horizon: must be finite', 'w', 'internal error: ValueError: x', ''):
        verdict = fuzz.judge(case, ComputeSnr.Response(success=False, message=message),
                             expectation)
        assert not verdict.ok, message
    assert fuzz.judge(case, ComputeSnr.Response(success=True, message='ok'),
                      expectation).kind == 'wrong'


def test_judge_flags_a_refusal_of_an_answerable_request(oracle):
    case = fuzz.Case('probability', {'energy': 2.0})
    response = ComputeProbability.Response(success=False, message='energy: must be > 0')
    assert fuzz.judge(case, response, oracle.expect(case)).kind == 'wrong'


# -- named hostile requests --------------------------------------------------------------------

HUGE = np.full(10 ** 6, 1.0)
NAMED = [
    # (service, fields, what the engine does: an answer (None) or the refused field)
    ('energy', {'p1': 0.0}, 'p1'),
    ('energy', {'p1': 1.0}, 'p1'),
    ('energy', {'p1': 1.0 + 1e-17}, 'p1'),
    ('energy', {'p1': 1.0 - 1e-17}, 'p1'),
    ('energy', {'p1': math.nextafter(1.0, 0.0)}, None),
    ('energy', {'p1': 5e-324}, None),
    ('energy', {'q1': 5e-324}, None),
    ('energy', {'p1': -0.5}, 'p1'),
    ('energy', {'p1': math.nan}, 'p1'),
    ('energy', {'p1': 0.9, 'p0': math.inf}, 'p0'),
    ('energy', {'p1': 0.9, 'q1': 0.1}, None),
    ('energy', {'p1': 0.9, 'q1': 0.2}, 'p1'),
    ('energy', {'p1': 0.9, 'q1': 1.0}, 'q1'),
    ('energy', {'p1': 0.9, 'p0': 0.9}, None),
    ('energy', {'p1': 0.9, 'w': [0.0, 0.0]}, 'w'),
    ('energy', {'p1': 0.9, 'w': [0.0, 1.0]}, None),
    ('energy', {'p1': 0.9, 'w': [1e300, 1e300]}, 'w'),
    ('energy', {'p1': 0.9, 'w': [1.0]}, 'w'),
    ('energy', {'p1': 0.9, 'w': HUGE}, 'w'),
    ('energy', {'p1': 0.9, 'horizon': -1.0}, 'horizon'),
    ('energy', {'p1': 0.9, 'horizon': 1e308}, 'horizon'),
    ('energy', {'p1': 0.9, 'horizon': 5e-324}, 'horizon'),
    ('snr', {'w': HUGE}, 'w'),
    ('snr', {'w': [math.inf, 0.0]}, 'w'),
    ('snr', {'horizon': math.nan}, 'horizon'),
    ('snr', {'horizon': 1e4}, None),
    ('probability', {'energy': 0.0}, None),
    ('probability', {'energy': -1.0}, 'energy'),
    ('probability', {'energy': math.inf}, 'energy'),
    ('probability', {'energy': 1e308}, None),
    ('probability', {'energy': 1.0, 'q0': 1.0}, 'q0'),
    ('plan', {'p1': 0.9, 'mode': 'bang-bang'}, 'mode'),
    ('plan', {'p1': 0.9, 'mode': 'ZOH'}, 'mode'),
    ('plan', {'p1': 0.9, 'mode': 'discrete'}, None),
    ('plan', {'p1': 0.9, 'mode': 'x' * 10_000}, 'mode'),
    ('plan', {'p1': 0.9, 'sample_time': 0.3}, 'sample_time'),
    ('plan', {'p1': 0.9, 'sample_time': 1e-7}, 'sample_time'),
    ('plan', {'p1': 0.9, 'sample_time': -0.1}, 'sample_time'),
    ('plan', {'p1': 0.9, 'horizon': 0.25}, 'horizon'),
    ('plan', {'p1': 0.9, 'w': np.full(10 ** 6, math.nan)}, 'w'),
    ('plan', {'q1': 1e-300, 'publish': True}, None),
]


@pytest.mark.parametrize('service, fields, refused', NAMED,
                         ids=[f'{s}-{i}' for i, (s, _, _) in enumerate(NAMED)])
def test_named_hostile_request(client, oracle, service, fields, refused):
    case = fuzz.Case(service, fields)
    assert oracle.expect(case).field == refused  # the engine's own verdict on this request
    verdict = check(client, oracle, case)
    assert verdict.kind == ('answer' if refused is None else 'refusal')


# -- property-based: any request ---------------------------------------------------------------

FLOATS = st.one_of(st.sampled_from(fuzz.HOSTILE_FLOATS), st.floats(),
                   st.floats(min_value=0.0, max_value=1.0))
PROBABILITIES = st.one_of(st.sampled_from(fuzz.HOSTILE_FLOATS),
                          st.floats(min_value=0.0, max_value=1.0),
                          st.floats(min_value=5e-324, max_value=1e-10),
                          st.floats(min_value=5e-324, max_value=1e-10).map(lambda q: 1.0 - q))
VECTORS = st.one_of(
    st.just([]),
    st.lists(st.floats(min_value=-10.0, max_value=10.0), min_size=N, max_size=N),
    st.lists(FLOATS, min_size=N, max_size=N),
    st.lists(FLOATS, max_size=5),
    st.just([0.0] * N),
    st.sampled_from([1.0, 0.0, math.nan]).map(lambda v: np.full(10 ** 6, v)),
)
MODES = st.one_of(st.sampled_from(fuzz.MODES),
                  st.text(st.characters(codec='utf-8', exclude_characters='\x00'), max_size=12))
STRATEGIES = {'p1': PROBABILITIES, 'q1': PROBABILITIES, 'p0': PROBABILITIES,
              'q0': PROBABILITIES, 'w': VECTORS, 'horizon': FLOATS, 'energy': FLOATS,
              'sample_time': st.one_of(FLOATS, st.sampled_from([0.1, 0.05, 0.01, 1e-6, 1e-7])),
              'mode': MODES, 'publish': st.booleans()}


def cases(service):
    names = fuzz.Generator.FIELDS[service]
    return st.fixed_dictionaries({}, optional={name: STRATEGIES[name] for name in names}).map(
        lambda fields: fuzz.Case(service, fields))


@pytest.mark.parametrize('service', ['energy', 'snr', 'probability', 'plan'])
@EXAMPLES
@given(data=st.data())
def test_any_request(client, oracle, service, data):
    check(client, oracle, data.draw(cases(service), label='case'))


@pytest.mark.skipif((os.cpu_count() or 1) < 2 or any(
    os.environ.get(name) for name in ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS')),
    reason='the difference needs OpenBLAS running with more than one thread')
def test_a_long_plan_is_bit_identical_to_the_offline_engine(client, oracle):
    case = fuzz.Case('plan', {'p1': 0.6699899024978807, 'q0': 0.6622071936263743,
                              'sample_time': 1e-6})
    verdict = check(client, oracle, case)
    assert verdict.exact, 'within 1e-12 but not bit-identical'


def test_random_mix_as_in_the_long_run(client, oracle):
    """The script's generator and checks, 300 requests (seed 11)."""
    import random
    generator = fuzz.Generator(random.Random(11), N)
    tally = fuzz.Tally()
    for _ in range(300):
        fuzz.fuzz_once(client, oracle, generator.case(), tally, TIMEOUT)
    assert tally.bad == 0, tally.failures
    assert tally.kinds['answer'] > 50 and tally.kinds['refusal'] > 50


# -- goals and state estimates -----------------------------------------------------------------

@pytest.mark.parametrize('fields', [
    {'p1': math.nan}, {'p1': 0.9, 'w': [1.0, 2.0, 3.0]}, {'p1': 0.9, 'mode': '\u2603'},
    {'p1': 0.9, 'sample_time': 1e-7}, {'p1': 0.9, 'horizon': math.inf},
    {'p1': 0.8, 'horizon': 0.3}, {'q1': 1e-12, 'horizon': 0.2, 'mode': 'discrete'},
    {'p1': 0.9, 'horizon': 30.0},
], ids=['nan', 'w-length', 'mode', 'steps', 'horizon-inf', 'short', 'tail', 'long-canceled'])
def test_hostile_execute_plan_goal(client, oracle, fields):
    verdict = fuzz.fuzz_goal(client, oracle, fuzz.Case('plan', fields), TIMEOUT)
    assert verdict.ok, verdict.detail


def test_hostile_state_estimates_are_ignored(client, oracle):
    import random
    publisher = client.node.create_publisher(
        StateEstimate, '/qeelgs/state',
        QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
    try:
        assert fuzz.wait_matched(publisher, TIMEOUT)
        for msg in fuzz.hostile_states(random.Random(5), N, 60):
            publisher.publish(msg)
            time.sleep(0.002)
        time.sleep(0.3)
        for case in fuzz.probe_cases():
            check(client, oracle, case)
    finally:
        client.node.destroy_publisher(publisher)


def test_node_survived_with_a_clean_log(node, client, oracle):
    for case in fuzz.probe_cases():
        check(client, oracle, case)
    assert node.alive
    assert not fuzz.log_alarms(node.stderr())


@pytest.mark.slow
def test_long_run(ros, run_args):
    assert fuzz.run(fuzz.parser().parse_args(run_args('fuzz'))) == 0
