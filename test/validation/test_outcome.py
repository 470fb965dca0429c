"""The policy of one comparison: pass, fail, or inconclusive when too few paths can decide."""

import math

import pytest
from qeelgs_ros.engine.equality import Probability
from qeelgs_ros.simulation import binomial_se, Estimate
from qeelgs_ros.validation.outcome import (aggregate, Case, Check, FAIL, INCONCLUSIVE,
                                           MIN_EVENTS, PASS, paths_for_events, statistical)


def proportion(p, paths):
    """Return the proportion estimate of ``p * paths`` events with its binomial SE."""
    return Estimate(p, binomial_se(p * paths, paths), paths, 'proportion')


@pytest.mark.parametrize('probabilities, rarest', [
    ((0.1,), 0.1), ((0.9,), 0.1), ((0.3,), 0.3), ((1e-7,), 1e-7), ((0.5, 1e-3, 0.8), 1e-3),
])
def test_paths_for_events_expects_min_events_of_the_rarest_outcome(probabilities, rarest):
    needed = paths_for_events(*probabilities)
    assert needed == math.ceil(round(MIN_EVENTS / rarest, 6))
    assert (needed - 1) * rarest < MIN_EVENTS <= needed * rarest * (1 + 1e-12)


def test_a_probability_near_one_uses_its_exact_complement():
    """1 - (1 - 1e-7) rounds to 9.99999999947e-8; the Probability's q is exact."""
    near_one = Probability.from_q(1e-7)
    assert paths_for_events(near_one) == 10 ** 8
    assert paths_for_events(near_one.p) == 10 ** 8 + 1  # what the rounded complement gives
    check = statistical('tail', 1, proportion(1.0, 2000), near_one, 'P')
    assert check.expected == near_one.p and check.paths_needed == 10 ** 8


def test_a_certain_event_cannot_be_decided_by_more_paths():
    assert paths_for_events(1.0) is None and paths_for_events(0.0) is None


def test_a_tail_target_with_too_few_paths_is_inconclusive():
    check = statistical('tail', 1, proportion(0.0, 2000), 1e-7, 'P(tail)')
    assert check.status == INCONCLUSIVE and not check.passed and check.inconclusive
    assert check.paths_needed == 10 ** 8
    assert '--paths 100000000' in check.detail
    record = check.to_dict()
    assert record['status'] == 'inconclusive' and record['paths_needed'] == 10 ** 8


def test_the_boundary_of_decidable():
    """At paths_for_events(p) paths the check is decided; one path fewer it is not."""
    p = 0.01
    decidable = paths_for_events(p)
    assert statistical('p', 1, proportion(p, decidable), p, '').status == PASS
    short = statistical('p', 1, proportion(p, decidable - 1), p, '')
    assert short.status == INCONCLUSIVE and short.paths_needed == decidable


def test_enough_paths_decide_pass_or_fail():
    passed = statistical('p', 1, proportion(0.101, 10_000), 0.1, 'P')
    assert passed.status == PASS and passed.paths_needed is None
    assert passed.to_dict()['status'] == 'pass'
    assert statistical('p', 1, proportion(0.2, 10_000), 0.1, 'P').status == FAIL  # 25 SE off
    # With enough expected events, an outcome never seen is a failure, not a shortage of paths.
    unseen = statistical('p', 1, proportion(0.0, 10_000), 0.1, 'P')
    assert unseen.status == FAIL and 'too few events seen' in unseen.detail


def test_paths_needed_of_a_mean():
    gap = Estimate(1.0, 0.1, 500)
    assert statistical('gap', 1, gap, 1.0, '', paths_needed=1000).status == INCONCLUSIVE
    assert statistical('gap', 1, gap, 1.0, '', paths_needed=500).status == PASS
    assert statistical('gap', 1, gap, 1.0, '').status == PASS


def test_aggregate_fail_before_inconclusive_before_pass():
    good = Case(proportion(0.5, 10_000), 0.5, 'good')
    tail = Case(proportion(0.0, 1000), 1e-4, 'tail')
    bad = Case(proportion(0.6, 10_000), 0.5, 'bad')
    assert aggregate('events', 5, [good], '').status == PASS
    undecided = aggregate('events', 5, [good, tail], '')
    assert undecided.status == INCONCLUSIVE and undecided.paths_needed == 10 ** 5
    failed = aggregate('events', 5, [good, tail, bad], '')
    assert failed.status == FAIL and failed.paths_needed is None


def test_deterministic_checks_pass_or_fail():
    assert Check('margin', True, 1.0, 1.0, relation='>=').status == PASS
    assert Check('margin', False, 0.5, 1.0, relation='>=').status == FAIL
