"""Monte Carlo validation of a piecewise-constant plant: check 1 on its time-varying chain."""

import math

import numpy as np
import pytest
from qeelgs_ros.engine import Model, ModelError, Solver
from qeelgs_ros.engine.equality import Probability
from qeelgs_ros.simulation import chain_items
from qeelgs_ros.validation import check_halfspace, prepare, run_validation, SE_MULTIPLE
from support.schedule_plants import DIRECTIONS, GRIDS, PLANTS, schedule_of

#: Paths per simulation: three simulations of seven steps take well under a second.
PATHS = 40_000
#: A boundary inside a step: the chain has runs and a straddling step.
SAMPLE_TIME = GRIDS['two']['misaligned']


@pytest.fixture(scope='module')
def solver():
    """Return the Solver of the two-segment plant (the second segment unstable)."""
    model = Model.from_schedule(schedule_of(PLANTS['two']), w=DIRECTIONS['two'][1],
                                x0=[0.2, -0.1], sample_time=SAMPLE_TIME)
    return Solver(model)


def test_the_checks_pass_on_a_time_varying_plant(solver):
    report = run_validation(solver, p1=0.9, p0=0.3, paths=PATHS, seed=3)
    assert report.passed, [check.to_dict() for check in report.checks]
    assert [check.name for check in report.checks] == [
        'halfspace_plan', 'halfspace_discrete_plan', 'halfspace_no_control',
        'halfspace_quantile_gap']
    assert sorted(report.skipped) == [2, 3, 4, 5, 6, 7, 8]
    assert all('schedule of 2 segments' in reason for reason in report.skipped.values())
    assert report.to_dict()['skipped'][0]['number'] == 2


def terminal_probability(setup, inputs):
    """Return ``P(w^T X_T >= a)`` of ZOH inputs on the schedule's chain, from its items."""
    w = setup.model.w
    mean = np.zeros(setup.model.state_dim)
    rows = iter(inputs)
    for A_d, B_d, _, count in chain_items(setup.sampled):
        for _ in range(count):
            mean = A_d @ mean + B_d @ next(rows)
    return Probability.from_z(setup.baseline.z + float(w @ mean) / setup.sd).p


def test_a_plan_for_the_first_segment_alone_fails_check_1(solver):
    setup = prepare(solver, p1=0.9, p0=0.3)
    model = setup.model
    first = PLANTS['two'][0]
    constant = Model.create(first['A'], first['B'], first['Sigma'], horizon=model.horizon,
                            w=model.w, x0=model.x0, threshold=model.threshold,
                            sample_time=SAMPLE_TIME)
    wrong = Solver(constant).plan(**setup.probabilities).u
    right = setup.solver.plan(**setup.probabilities).u
    # What each plan reaches on the schedule's chain: the right one p1, the wrong one far off.
    assert terminal_probability(setup, right) == pytest.approx(0.9, abs=1e-12)
    reached = terminal_probability(setup, wrong)
    se = math.sqrt(reached * (1.0 - reached) / PATHS)
    assert abs(reached - 0.9) > 4 * SE_MULTIPLE * se
    checks = {check.name: check for check in check_halfspace(setup, PATHS, seed=4, inputs=wrong)}
    plan = checks['halfspace_plan']
    assert not plan.passed
    assert abs(plan.value - reached) <= SE_MULTIPLE * plan.se
    assert checks['halfspace_no_control'].passed


def test_checks_a_schedule_cannot_run_are_refused_when_selected(solver):
    with pytest.raises(ModelError) as caught:
        run_validation(solver, p1=0.9, paths=1000, checks=[1, 2])
    assert caught.value.field == 'checks'
    assert caught.value.reason.startswith('check 2 (continuous matched filter')
    report = run_validation(solver, p1=0.9, paths=1000, checks=[1])
    assert report.skipped == {} and len(report.checks) == 4
