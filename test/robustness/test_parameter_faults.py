"""
Parameter faults: invalid updates are refused with a reason, and no answer ever mixes models.

One node subprocess serves the module.  Every fault of :mod:`support.faults`
is sent once (refused, the parameters and the answers stay as they were), then
random sequences of valid and invalid updates run while a second client queries
without pause; its answers must each come from one model that could have been
serving at that moment.  The same holds when whole schedules of segments (new
segment names among them) replace the plant and each other.  The long run
(``-m slow``, options in ``--faults-args``; ``tools/parameter_faults.py``) runs
300 sequences.
"""

import os
import random
import time

import pytest
from qeelgs_interfaces.srv import ComputeMinEnergy, ComputeSnr
from qeelgs_ros.node import conversions
from qeelgs_ros.params import load_parameter_file
from rcl_interfaces.msg import SetParametersResult
from support import faults, fuzz
from support.paths import CONFIG
from support.ros_harness import RosClient

pytestmark = pytest.mark.ros

TIMEOUT = 20.0
BASES = faults.base_parameters()
DRONE_STATE = faults.State(BASES['drone_altitude.yaml'])
LABELS = sorted(faults.UpdateGenerator(random.Random(0), BASES).faults(DRONE_STATE))


# -- the checks can fail ----------------------------------------------------------------------

def test_the_oracle_refuses_what_the_engine_refuses():
    bad = faults.Change('system.Sigma', [0.25, 0.0, 0.0, -0.25])
    outcome, state = faults.expect_set(DRONE_STATE, [bad])
    assert not outcome.accepted and outcome.field == 'system.Sigma' and state is DRONE_STATE
    good = faults.Change('system.Sigma', [0.36, 0.0, 0.0, 0.16])
    outcome, state = faults.expect_set(DRONE_STATE, [good])
    assert outcome.accepted and state.model['system.Sigma'] == [0.36, 0.0, 0.0, 0.16]
    outcome, _ = faults.expect_set(DRONE_STATE, [good, bad])
    assert not outcome.accepted  # all or nothing


def test_judge_result_flags_wrong_outcomes():
    refuse = faults.Outcome(False, field='horizon')
    assert faults.judge_result(refuse, SetParametersResult(successful=True), [])
    assert faults.judge_result(refuse, SetParametersResult(successful=False), [])
    assert faults.judge_result(refuse, SetParametersResult(
        successful=False, reason='sample_time: horizon 1.05 is not ...'), [])
    assert not faults.judge_result(refuse, SetParametersResult(
        successful=False, reason='horizon: must be > 0, got -1.0'), [])
    assert faults.judge_result(faults.Outcome(True), SetParametersResult(
        successful=False, reason='x'), [])


def test_timeline_allows_only_the_models_that_could_serve():
    timeline = faults.Timeline(DRONE_STATE)
    timeline.add(10.0, 11.0, DRONE_STATE)
    timeline.add(20.0, 21.0, DRONE_STATE)
    assert timeline.allowed(5.0, 6.0) == [0]
    assert timeline.allowed(10.5, 10.6) == [0, 1]
    assert timeline.allowed(12.0, 13.0) == [1]
    assert timeline.allowed(12.0, 20.5) == [1, 2]
    assert timeline.allowed(22.0, 23.0) == [2]


def test_a_concurrent_answer_from_a_refused_model_is_flagged():
    timeline = faults.Timeline(DRONE_STATE)
    prober = faults.Prober(None, TIMEOUT)
    refused = faults.State(dict(DRONE_STATE.model, **{'system.Sigma': [1.0, 0.0, 0.0, 1.0]}))
    case = fuzz.Case('snr', {})
    for state, mixed in ((DRONE_STATE, 0), (refused, 1)):
        result = fuzz.Oracle(faults.model_of(state)).expect(case).result
        response = conversions.success(ComputeSnr.Response(), result)
        prober.records = [(1.0, 2.0, case, response)]
        counts, _ = faults.check_prober(prober, timeline)
        assert counts['mixed or stale'] == mixed


# -- every fault, once ---------------------------------------------------------------------

@pytest.mark.parametrize('label', LABELS)
def test_fault_is_refused_and_the_model_keeps_serving(client, label):
    rng = random.Random(label)
    state = DRONE_STATE
    reset = faults.Update([faults.Change(name, value, faults.UpdateGenerator._array_type(value))
                           for name, value in state.model.items()]
                          + [faults.Change(name, value)
                             for name, value in faults.NODE_DEFAULTS.items()], True, 'reset')
    assert all(r.successful for r in faults.send(client, reset, TIMEOUT))
    update = faults.UpdateGenerator(rng, BASES).invalid(state, label)
    outcome, after = faults.expect_set(state, update.changes)
    assert not outcome.accepted, f'{label} is no fault of the drone model'
    results = faults.send(client, update, TIMEOUT)
    assert results is not None and len(results) == 1
    problem = faults.judge_result(outcome, results[0], [])
    assert problem is None, f'{update.describe()}: {problem}'
    assert results[0].reason, 'refused without a reason'
    assert faults.check_values(client, after, TIMEOUT) == []
    assert faults.check_probes(client, after, rng, TIMEOUT) == []


# -- random sequences with a concurrent client -------------------------------------------------

def test_random_sequences_never_serve_a_mix(client, node):
    tally = faults.Tally()
    with RosClient('test_parameter_faults_prober') as other:
        assert fuzz.wait_services(other)
        state = faults.State(BASES['drone_altitude.yaml'])
        timeline = faults.Timeline(state)
        prober = faults.Prober(other, TIMEOUT, limit=5000)
        prober.start()
        try:
            for index in range(6):
                state = faults.run_sequence(client, index, 2, 8, state, BASES, tally, TIMEOUT,
                                            timeline)
        finally:
            prober.stop_event.set()
            prober.join(2 * TIMEOUT)
    counts, failures = faults.check_prober(prober, timeline)
    print(f'\n{tally.counts["updates"]} updates ({tally.counts["accepted"]} accepted, '
          f'{tally.counts["refused"]} refused); concurrent answers {counts["answers"]}, '
          f'{counts["while an update was being applied"]} during an update')
    assert tally.counts['failures'] == 0, '\n'.join(tally.failures)
    assert tally.counts['accepted'] > 10 and tally.counts['refused'] > 10
    assert prober.lost == 0
    assert counts['answers'] > 20 and counts['mixed or stale'] == 0, failures


def test_node_survived_the_faults(node, client):
    assert node.alive
    assert not fuzz.log_alarms(node.stderr())


@pytest.mark.slow
def test_long_run(ros, run_args):
    assert faults.run(faults.parser().parse_args(run_args('faults'))) == 0


# -- schedules of segments switched at run time ------------------------------------------------

def schedule_state(names=('coast', 'brake'), durations=(1.0, 1.5)):
    """Return the :class:`faults.State` of the vehicle's schedule, renamed and re-timed."""
    flat = load_parameter_file(os.path.join(CONFIG, 'vehicle_coast_brake.yaml'))
    model = faults.plain_parameters(flat)
    model.update({'system.segments': list(names), 'horizon': float(sum(durations))})
    for name, old, duration in zip(names, ('coast', 'brake'), durations):
        model[f'system.{name}.duration'] = float(duration)
        for part in ('A', 'B', 'Sigma'):
            model[f'system.{name}.{part}'] = [float(v) for v in flat[f'system.{old}.{part}']]
        model[f'system.{name}.R'] = []
    return faults.State(model)


def switch_to(state):
    """Return the atomic update that sets every model value of ``state``."""
    return faults.Update([faults.Change(name, value, faults.UpdateGenerator._array_type(value))
                          for name, value in state.model.items()], True, 'switch')


def test_an_answer_of_the_first_segment_alone_is_flagged():
    timeline = faults.Timeline(schedule_state())
    prober = faults.Prober(None, TIMEOUT)
    first = dict(schedule_state().model)
    for part in ('A', 'B', 'Sigma'):
        first[f'system.{part}'] = first[f'system.coast.{part}']
    first['system.segments'] = []
    case = fuzz.Case('energy', {'p1': 0.9})
    for state, mixed in ((schedule_state(), 0), (faults.State(first), 1)):
        result = fuzz.Oracle(faults.model_of(state)).expect(case).result
        response = conversions.success(ComputeMinEnergy.Response(), result)
        prober.records = [(1.0, 2.0, case, response)]
        counts, _ = faults.check_prober(prober, timeline)
        assert counts['mixed or stale'] == mixed


def test_schedule_switches_never_serve_a_mix(client, node):
    """Whole schedules set atomically, new segment names included, while a client queries."""
    drone = faults.State(BASES['drone_altitude.yaml'])
    assert all(r.successful for r in faults.send(client, switch_to(drone), TIMEOUT))
    schedules = [schedule_state(), schedule_state(('glide', 'stop'), (0.7, 1.3)),
                 schedule_state(('coast', 'brake'), (1.2, 1.3))]
    bad = schedule_state(('roll', 'halt'), (1.0, 1.5))
    bad.model['system.halt.B'] = [0.0, 0.6, 1.0]
    ghost = faults.Update(switch_to(schedules[0]).changes
                          + [faults.Change('system.ghost.A', [1.0, 0.0, 0.0, 1.0])], True)
    refusals = [(switch_to(bad), 'system.halt.B: '), (ghost, 'system.ghost.A: '),
                (faults.Update([faults.Change('system.C', [1.0])], True), 'system.C: ')]
    rng = random.Random(13)
    with RosClient('test_parameter_faults_schedule_prober') as other:
        assert fuzz.wait_services(other)
        timeline = faults.Timeline(drone)
        prober = faults.Prober(other, TIMEOUT, limit=5000)
        prober.start()
        state = drone
        try:
            for target in schedules + [drone] + schedules[::-1] + [drone]:
                sent = time.monotonic()
                results = faults.send(client, switch_to(target), TIMEOUT)
                assert results is not None and results[0].successful, results
                timeline.add(sent, time.monotonic(), target)
                state = target
                assert faults.check_probes(client, state, rng, TIMEOUT) == []
                update, words = refusals[len(timeline.versions) % len(refusals)]
                results = faults.send(client, update, TIMEOUT)
                assert results is not None and not results[0].successful
                assert results[0].reason.startswith(words), results[0].reason
                assert faults.check_probes(client, state, rng, TIMEOUT) == []
        finally:
            prober.stop_event.set()
            prober.join(2 * TIMEOUT)
    counts, failures = faults.check_prober(prober, timeline)
    assert prober.lost == 0
    assert counts['answers'] > 20 and counts['mixed or stale'] == 0, failures
    assert faults.send(client, switch_to(drone), TIMEOUT)[0].successful
