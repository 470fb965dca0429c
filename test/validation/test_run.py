"""The run: selection, progress, determinism, the quick validation of the action, cancel."""

import json

import pytest
from qeelgs_ros.engine import Model, ModelError, Solver
from qeelgs_ros.validation import (check_continuous, check_halfspace, check_kl, FAILED,
                                   INCONCLUSIVE, PASSED, prepare, run_validation,
                                   SimulationCache, Stopped, validate_quick, ValidationReport)
from validation_cases import assert_all_pass, DRONE, PATHS, REFERENCE


def test_reference_like_system_checks_1_to_3():
    setup = prepare(Solver(Model.create(**REFERENCE)), p1=0.9, p0=0.7)
    cache = SimulationCache()
    checks = (check_halfspace(setup, PATHS, seed=3, cache=cache)
              + check_continuous(setup, PATHS, seed=3, cache=cache)
              + check_kl(setup, PATHS, seed=3, cache=cache))
    assert_all_pass(checks)


def test_run_validation_report_and_determinism():
    solver = Solver(Model.create(**DRONE))
    calls = []
    report = run_validation(solver, p1=0.9, p0=0.7, paths=5000, seed=5,
                            checks=(1, 2, 3, 7), progress=lambda *a: calls.append(a))
    assert report.passed
    assert {c.number for c in report.checks} == {1, 2, 3, 7}
    record = json.loads(json.dumps(report.to_dict(), allow_nan=False))
    assert record['passed'] is True
    for item in record['checks']:
        assert {'name', 'passed', 'value', 'expected', 'se'} <= set(item)
    fractions = [call[0] for call in calls]
    assert fractions == sorted(fractions) and fractions[-1] == 1.0
    again = run_validation(solver, p1=0.9, p0=0.7, paths=5000, seed=5, checks=(1, 2, 3, 7))
    assert again.checks == report.checks
    other = run_validation(solver, p1=0.9, p0=0.7, paths=5000, seed=6, checks=(1,))
    assert other.check('halfspace_plan').value != report.check('halfspace_plan').value
    # A check's numbers do not depend on which other checks run.
    alone = run_validation(solver, p1=0.9, p0=0.7, paths=5000, seed=5, checks=(3,))
    assert alone.check('kl_continuous') == report.check('kl_continuous')
    assert 'histograms' in report.data and 'sampling' in report.data


def test_run_validation_rejects_bad_input():
    solver = Solver(Model.create(**DRONE))
    with pytest.raises(ModelError, match='checks'):
        run_validation(solver, p1=0.9, checks=(9,))
    with pytest.raises(ModelError, match='paths'):
        run_validation(solver, p1=0.9, paths=0)
    with pytest.raises(ModelError, match='p1'):
        run_validation(solver, p1=1.5)
    with pytest.raises(ModelError, match='p1'):
        run_validation(solver)


def test_validate_quick_for_the_action():
    solver = Solver(Model.create(**DRONE))
    feedback = []
    result = validate_quick(solver, p1=0.9, p0=0.7, paths=PATHS, seed=0,
                            progress=lambda *a: feedback.append(a))
    assert result.passed and all(result.check_passed)
    assert result.p1_expected == 0.9 and result.p0_expected == 0.7
    assert result.energy == pytest.approx(1.1465554336230215, rel=1e-12)
    assert abs(result.kl_estimate - result.energy) < 4 * result.kl_se
    assert len(result.check_names) == len(result.check_passed) == 8
    record = result.to_dict()
    for key in ('p1_expected', 'p1_estimate', 'p1_se', 'p0_expected', 'p0_estimate', 'p0_se',
                'p1_continuous_estimate', 'p1_continuous_se', 'energy', 'kl_estimate', 'kl_se',
                'check_names', 'check_passed', 'passed', 'paths'):
        assert key in record
    json.dumps(record, allow_nan=False)
    # Feedback: the fraction grows to 1 and the estimate shown is always that of p1.
    assert [f[0] for f in feedback] == sorted(f[0] for f in feedback)
    assert feedback[-1][0] == 1.0
    assert all(abs(f[1] - 0.9) < 0.05 for f in feedback)
    assert feedback[-1][1] == result.p1_estimate


def test_cancel_between_chunks():
    solver = Solver(Model.create(**DRONE))
    seen = []

    def should_stop():
        return len(seen) >= 2
    with pytest.raises(Stopped) as info:
        validate_quick(solver, p1=0.9, p0=0.7, paths=200_000, seed=0,
                       progress=lambda *a: seen.append(a), should_stop=should_stop)
    assert info.value.checks == ()
    assert info.value.partial is not None and not info.value.partial.complete


def test_run_status_passed_failed_or_inconclusive():
    """A tail target with too few paths makes the run inconclusive, not failed."""
    solver = Solver(Model.create(**DRONE))
    tail = run_validation(solver, q1=1e-7, p0=0.5, paths=2000, seed=0, checks=(1, 7))
    assert tail.status == INCONCLUSIVE and not tail.passed
    assert tail.paths_needed == max(c.paths_needed for c in tail.checks if c.inconclusive)
    assert tail.paths_needed == pytest.approx(1e8, rel=1e-6)
    record = json.loads(json.dumps(tail.to_dict(), allow_nan=False))
    assert record['status'] == 'inconclusive' and record['paths_needed'] == tail.paths_needed
    assert {item['status'] for item in record['checks']} == {'pass', 'inconclusive'}
    decided = run_validation(solver, p1=0.9, p0=0.7, paths=5000, seed=5, checks=(1,))
    assert decided.status == PASSED and decided.paths_needed is None
    # A wrong plan fails check 1; failure outranks an inconclusive check in the same run.
    setup = prepare(solver, p1=0.9, p0=0.7)
    plan = setup.solver.plan(**setup.probabilities)
    wrong = check_halfspace(setup, PATHS, seed=0, inputs=0.8 * plan.u)
    mixed = ValidationReport(passed=False, checks=tuple(wrong) + tail.checks, paths=PATHS,
                             seed=0, setup=setup)
    assert mixed.status == FAILED
