"""Check 8: the engine's feedback policy in the closed loop on the sampled chain."""

import dataclasses
import json
import math
import os

import numpy as np
import pytest
from qeelgs_ros.cli.main import main
from qeelgs_ros.engine import Model, Solver
from qeelgs_ros.simulation import Stopped
from qeelgs_ros.validation import prepare, run_validation
from qeelgs_ros.validation.feedback import check_feedback, feedback_answer, NUMBER
from qeelgs_ros.validation.simulations import SimulationCache
from support.paths import ROOT
from validation_cases import assert_all_pass, DRONE, names, PATHS

#: A damped planar base: 4 states, 2 inputs, a given initial state.
PLANAR = {'A': [[0, 1, 0, 0], [0, -0.4, 0, 0], [0, 0, 0, 1], [0, 0, 0, -0.8]],
          'B': [[0, 0], [1, 0.2], [0, 0], [0.1, 1]], 'Sigma': np.diag([0.02, 0.2, 0.03, 0.3]),
          'horizon': 1.5, 'w': [1, 0.3, 0.5, 0.1], 'x0': [0.05, 0, -0.1, 0],
          'sample_time': 0.1}
#: B = I and M = Sigma^-1: kappa = 1, so the feedback optimum is kl(p1 || p0).
KAPPA_CONSTANT = {'A': [[-0.5, 1.0], [0.0, -1.0]], 'B': np.eye(2),
                  'Sigma': [[0.5, 0.1], [0.1, 0.3]], 'horizon': 1.0, 'w': [1.0, 0.5],
                  'sample_time': 0.125}


def test_check_8_passes_on_the_drone(setup):
    checks = names(check_feedback(setup, PATHS, seed=0))
    assert_all_pass(checks.values())
    assert set(checks) == {'feedback_probability', 'feedback_energy',
                           'feedback_below_open_loop'}
    answer = feedback_answer(setup).result
    assert checks['feedback_probability'].expected == 0.9
    assert checks['feedback_energy'].expected == answer.e_min_feedback_zoh
    # The closed loop costs less than the open-loop plan, and more than the floor.
    assert answer.kl_floor < checks['feedback_energy'].value < answer.e_min_zoh
    assert all(check.number == NUMBER for check in checks.values())


@pytest.mark.parametrize('plant, request_', [
    (PLANAR, {'p1': 0.85}),
    (KAPPA_CONSTANT, {'p1': 0.9, 'p0': 0.6}),
    (DRONE, {'p1': 0.3, 'p0': 0.7}),
])
def test_check_8_passes_on_other_plants(plant, request_):
    setup = prepare(Solver(Model.create(**plant)), **request_)
    assert_all_pass(check_feedback(setup, PATHS, seed=1))


def test_kappa_constant_sampled_optimum_lies_above_the_floor():
    """With kappa = 1 the continuous optimum is the floor kl; the sampled one lies above."""
    setup = prepare(Solver(Model.create(**KAPPA_CONSTANT)), p1=0.9, p0=0.6)
    result = feedback_answer(setup).result
    kl = 0.9 * math.log(0.9 / 0.6) + 0.1 * math.log(0.1 / 0.4)
    assert result.e_min_feedback == pytest.approx(kl, rel=1e-9)
    checks = names(check_feedback(setup, PATHS, seed=2))
    assert checks['feedback_energy'].value > kl
    assert checks['feedback_energy'].value - kl > 4 * checks['feedback_energy'].se


def test_check_8_fails_for_a_policy_with_alpha_scaled_by_0_8(setup):
    """0.8 alpha reaches about 0.87 at about 0.58: 13 and 90 SE off at 20000 paths."""
    policy = feedback_answer(setup).policy
    wrong = dataclasses.replace(policy, alpha=0.8 * policy.alpha)
    checks = names(check_feedback(setup, PATHS, seed=0, policy=wrong))
    for name in ('feedback_probability', 'feedback_energy'):
        assert checks[name].status == 'fail', name
    assert checks['feedback_probability'].value == pytest.approx(0.873, abs=0.01)
    # The engine's own evaluation of the wrong policy agrees with the simulation.
    energy, probability, _ = wrong.evaluate(feedback_answer(setup).frame.start)
    assert abs(checks['feedback_probability'].value - probability) <= (
        4 * checks['feedback_probability'].se)
    assert abs(checks['feedback_energy'].value - energy) <= 4 * checks['feedback_energy'].se


def test_check_8_is_inconclusive_for_a_tail_target_with_too_few_paths():
    setup = prepare(Solver(Model.create(**DRONE)), q1=1e-6, p0=0.5)
    checks = names(check_feedback(setup, 1000, seed=0))
    for check in checks.values():
        assert check.status == 'inconclusive' and not check.passed, check.name
        assert check.paths_needed == pytest.approx(1e7, rel=1e-6)
        assert f'--paths {check.paths_needed}' in check.detail


def test_check_8_keeps_its_run_in_the_cache_and_reports_progress(setup):
    cache = SimulationCache()
    seen = []
    check_feedback(setup, 5000, seed=3, cache=cache,
                   progress=lambda fraction, estimate, se: seen.append((fraction, estimate)))
    assert cache.feedback is not None and cache.feedback.result.paths == 5000
    assert seen and seen[-1][0] == 1.0
    assert all(b[0] > a[0] for a, b in zip(seen, seen[1:]))
    assert seen[-1][1] == cache.feedback.result['event'].value


def test_check_8_stops_on_request(setup):
    with pytest.raises(Stopped):
        check_feedback(setup, 5000, seed=0, should_stop=lambda: True)


def test_run_validation_carries_check_8_in_its_record():
    solver = Solver(Model.create(**DRONE))
    report = run_validation(solver, p1=0.9, p0=0.7, paths=4000, seed=0, checks=[8])
    assert {check.number for check in report.checks} == {8}
    record = report.to_dict()
    assert record['skipped'] == []
    figures = report.data['feedback'].answer.result
    assert record['e_min_feedback_zoh'] == figures.e_min_feedback_zoh
    names_ = [c['name'] for c in record['checks']]
    assert names_[:2] == ['feedback_probability', 'feedback_energy']


def test_run_validation_skips_check_8_without_a_sample_time():
    solver = Solver(Model.create(**dict(DRONE, sample_time=None)))
    report = run_validation(solver, p1=0.9, p0=0.7, paths=2000, seed=0)
    assert {check.number for check in report.checks} == set(range(1, 8))
    assert set(report.skipped) == {8} and 'no sample time' in report.skipped[8]
    assert report.to_dict()['skipped'][0]['number'] == 8
    assert 'e_min_feedback_zoh' not in report.to_dict()
    chosen = run_validation(solver, p1=0.9, p0=0.7, paths=2000, seed=0, checks=[8])
    assert chosen.skipped == {} and {c.number for c in chosen.checks} == {8}


def test_run_validation_runs_check_8_by_default_with_a_sample_time():
    report = run_validation(Solver(Model.create(**DRONE)), p1=0.9, p0=0.7, paths=2000, seed=0)
    assert {check.number for check in report.checks} == set(range(1, 9))
    assert report.skipped == {} and report.passed


def test_run_validation_stops_within_check_8():
    calls = []

    def should_stop():
        calls.append(1)
        return len(calls) > 2
    with pytest.raises(Stopped) as stopped:
        run_validation(Solver(Model.create(**DRONE)), p1=0.9, p0=0.7, paths=100_000, seed=0,
                       checks=[8], should_stop=should_stop)
    assert stopped.value.checks == ()


def test_cli_runs_check_8_and_carries_it_in_json(capsys):
    params = os.path.join(ROOT, 'config', 'drone_altitude.yaml')
    code = main(['validate', '--params', params, '--p1', '0.9', '--p0', '0.7', '--checks', '8',
                 '--paths', '4000', '--json'])
    record = json.loads(capsys.readouterr().out)
    assert code == 0 and record['passed']
    assert {c['name'] for c in record['checks']} == {
        'feedback_probability', 'feedback_energy', 'feedback_below_open_loop'}
    assert 0 < record['kl_floor'] < record['e_min_feedback'] < record['e_min']
    assert record['e_min_feedback_zoh'] == pytest.approx(
        [c for c in record['checks'] if c['name'] == 'feedback_energy'][0]['expected'])
    code = main(['validate', '--params', params, '--p1', '0.9', '--checks', '8',
                 '--paths', '4000'])
    out = capsys.readouterr().out
    assert code == 0 and '8  feedback_below_open_loop' in out


def test_check_8_for_a_target_equal_to_the_baseline_commands_nothing():
    setup = prepare(Solver(Model.create(**DRONE)), p1=0.7, p0=0.7)
    checks = names(check_feedback(setup, 4000, seed=0))
    assert set(checks) == {'feedback_probability', 'feedback_energy'}
    assert_all_pass(checks.values())
    assert checks['feedback_energy'].value == 0.0
