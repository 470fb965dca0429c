"""
Concurrent load: clients, a streaming plan and model switches at once.

One node subprocess serves the module.  Four clients (threads of this
process, each its own node and executor) send 100 mixed requests each while
an ExecutePlan goal streams commands at 100 Hz and the model is switched
between A and B; every answer must equal the engine's on A or on B, and the
command stream must have no gap.  The same code with 8 clients x 1,000
requests in separate processes is the long run (``-m slow``, options in
``--load-args``; ``tools/load_test.py``).  Latencies are printed, never
asserted.
"""

import os
import time

import pytest
from qeelgs_interfaces.srv import ComputeMinEnergy, PlanTrajectory
from support import fuzz, load

pytestmark = pytest.mark.ros

TIMEOUT = 20.0
DEPTH = load.DEFAULT_CLIENT_DEPTH


@pytest.fixture(scope='module')
def oracles():
    _, _, model_a, model_b = load.models()
    return fuzz.Oracle(model_a), fuzz.Oracle(model_b)


# -- the checks can fail ----------------------------------------------------------------------

def test_every_valid_request_of_the_pool_tells_a_from_b(oracles):
    for case in load.request_pool():
        a, b = (oracle.expect(case) for oracle in oracles)
        if a.result is None:
            assert a.field is not None and a.field == b.field, case.describe()
        else:
            assert load.results_differ(a.result, b.result), case.describe()


def test_an_answer_mixing_a_and_b_matches_neither(oracles):
    case = fuzz.Case('energy', {'p1': 0.9})
    a, b = (oracle.expect(case) for oracle in oracles)
    response = ComputeMinEnergy.Response(success=True, message='ok')
    for name, kind in response.get_fields_and_field_types().items():
        if name not in ('success', 'message'):
            setattr(response, name, fuzz._expected_field(kind, getattr(a.result, name, None)))
    assert fuzz.judge(case, response, a).ok and not fuzz.judge(case, response, b).ok
    response.r2 = b.result.r2  # one field of B's Gramians with A's baseline
    assert not fuzz.judge(case, response, a).ok and not fuzz.judge(case, response, b).ok


def test_the_stream_analysis_counts_a_gap_and_a_wrong_row(oracles):
    plan = oracles[0].solver.plan(p1=0.9)
    rows = [(0.01 * k, list(plan.u[k])) for k in range(plan.steps)]
    feedback = [(t, k, k * plan.sample_time) for k, (t, _) in enumerate(rows)]
    assert load.analyze_stream(rows, feedback, plan, plan.steps, 0.1)['wrong_rows'] == 0
    gap = load.analyze_stream(rows[:4] + rows[5:], feedback, plan, plan.steps, 0.1)
    assert gap['missing'] == 1 and gap['wrong_rows'] == 5
    late = load.analyze_stream(rows, feedback[:3] + feedback[4:], plan, plan.steps, 0.1)
    assert late['feedback_missing'] == 1


# -- the load ----------------------------------------------------------------------------------

def test_concurrent_clients_stream_and_switches(client):
    results = load.run_load(client, clients=4, requests=100, seed=3, dt=0.01,
                            stream_seconds=60.0, switch_period=0.05, timeout=TIMEOUT,
                            max_seconds=60.0, processes=False, depth=DEPTH)
    args = load.parser().parse_args(['--clients', '4', '--requests', '100', '--seed', '3',
                                     '--threads'])
    text = load.report(args, os.environ['ROS_DOMAIN_ID'], results, False, [], 0, 0.0)
    print('\n' + text)
    counts, _, failures = load.summarize(results)
    assert counts['sent'] == 400, text
    assert counts['lost'] == 0 and counts['mismatched'] == 0, failures
    assert counts['model A'] + counts['model B'] + counts['same on A and B'] == 400
    switcher = results['switcher']
    assert switcher.counts['switches'] >= 2, text
    assert switcher.counts['invalid accepted'] == 0, switcher.failures
    assert switcher.counts['probe wrong'] == 0 and switcher.counts['probe lost'] == 0, \
        switcher.failures
    assert results['goal_canceled'] and results['stream_covered_load'], text
    stream = results['stream']
    assert stream['published'] > 0 and stream['missing'] == 0 and stream['wrong_rows'] == 0, text
    assert stream['feedback_missing'] == 0 and stream['feedback_in_order'], text
    assert stream['feedback_times_exact'], text
    assert results['node_served'] == counts['sent'] + switcher.counts['probes sent'], text


def test_a_burst_of_pipelined_requests_is_answered(client):
    """Thirty requests in flight at once from one client, to one query service and plans."""
    burst = 30
    pending = []
    for srv_type, name, make in (
            (ComputeMinEnergy, 'compute_min_energy',
             lambda k: ComputeMinEnergy.Request(p1=0.5 + 0.4 * k / burst)),
            (PlanTrajectory, 'plan_trajectory',
             lambda k: PlanTrajectory.Request(p1=0.5 + 0.4 * k / burst))):
        service = fuzz.service_client(client, srv_type, name, 1000)
        assert service.wait_for_service(TIMEOUT)
        pending.append((name, service, [make(k) for k in range(burst)]))
    time.sleep(0.2)
    futures = {name: [service.call_async(request) for request in requests]
               for name, service, requests in pending}
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline and not all(
            f.done() for group in futures.values() for f in group):
        time.sleep(0.02)
    answered = {name: sum(f.done() for f in group) for name, group in futures.items()}
    for name, service, _ in pending:
        for future in futures[name]:
            if not future.done():
                service.remove_pending_request(future)
    assert answered == {name: burst for name in futures}, answered


def test_node_survived_the_load(node, client, oracles):
    for case in fuzz.probe_cases():
        verdict = fuzz.fuzz_once(client, oracles[0], case, fuzz.Tally(), TIMEOUT)
        assert verdict.ok, verdict.detail
    assert node.alive
    assert not fuzz.log_alarms(node.stderr())


@pytest.mark.slow
def test_long_run(ros, run_args):
    assert load.run(load.parser().parse_args(run_args('load'))) == 0
