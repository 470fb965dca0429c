"""
Monte Carlo of the closed loop on the full sampled chain, policy in the loop.

Every path integrates the exact ZOH chain ``x_{k+1} = A_d x_k + B_d U_k + xi_k`` of the
n-state plant, with ``U_k`` from the policy applied to the current state; the event
frequency and the mean energy must match the engine's p1 and ``e_min_feedback_zoh``
within 4 standard errors.  A policy with its multipliers scaled by 0.8 must fail.
"""

import dataclasses

import numpy as np
import pytest
from qeelgs_ros.simulation import halfspace
from qeelgs_ros.simulation.closed_loop import ENERGY, simulate_feedback
from test_feedback import answer, drone, kappa_constant, planar

#: Paths per check (the simulation runs them in chunks, so memory stays bounded).
PATHS = 40000


def simulate(model, sampled, policy, paths=PATHS, seed=0):
    """
    Return ``(event mean, its SE, energy mean, its SE)`` of the closed loop.

    The event is ``w^T x_N >= policy.offset``: the threshold at which the baseline is
    the p0 the policy was computed for (the model's threshold when p0 is the model's).
    """
    result = simulate_feedback(sampled.chain, policy, paths, seed=seed,
                               statistics={'event': halfspace(model.w, policy.offset)},
                               x0=model.x0, P0=model.P0)
    event, energy = result['event'], result[ENERGY]
    return event.value, event.se, energy.value, energy.se


CASES = {
    'drone': (drone, {'p1': 0.9, 'p0': 0.7}, 0.1),
    'drone_lower': (drone, {'p1': 0.3, 'p0': 0.7}, 0.1),
    'planar': (planar, {'p1': 0.85}, 0.1),
    'planar_random_start': (lambda: planar(P0=np.diag([0.01, 0.02, 0.01, 0.0])),
                            {'p1': 0.8}, 0.1),
    'kappa_constant': (kappa_constant, {'p1': 0.9, 'p0': 0.6}, 0.125),
    'kappa_constant_model_baseline': (kappa_constant, {'p1': 0.95}, 0.125),
}


@pytest.mark.parametrize('name', sorted(CASES))
def test_closed_loop_matches_probability_and_energy(name):
    plant, target, dt = CASES[name]
    model = plant()
    closed, solver = answer(model, sample_time=dt, **target)
    sampled = solver.cache.sampled(model.horizon, dt)
    event, event_se, energy, energy_se = simulate(model, sampled, closed.policy)
    result = closed.result
    if 'p0' not in target:
        assert closed.policy.offset == pytest.approx(model.threshold, abs=1e-12)
    assert abs(event - result.p1) <= 4 * event_se
    assert abs(energy - result.e_min_feedback_zoh) <= 4 * energy_se + 2 * (
        result.e_min_feedback_zoh_grid_error)
    if result.feedback_ratio < 0.95:
        assert result.e_min_zoh - energy > 4 * energy_se


def test_scaled_policy_fails_the_check():
    model = drone()
    closed, solver = answer(model, p1=0.9, p0=0.7, sample_time=0.1)
    wrong = dataclasses.replace(closed.policy, alpha=0.8 * closed.policy.alpha)
    event, event_se, energy, energy_se = simulate(model, solver.cache.sampled(1.0, 0.1), wrong)
    result = closed.result
    assert (abs(event - result.p1) > 4 * event_se
            or abs(energy - result.e_min_feedback_zoh) > 4 * energy_se)


def test_clipped_policy_matches_its_evaluation():
    model = drone()
    free, solver = answer(model, p1=0.9, p0=0.7, sample_time=0.1)
    largest = max(float(np.abs(free.policy.command(k, model.x0)).max())
                  for k in range(free.policy.steps))
    clipped = answer(model, p1=0.9, p0=0.7, sample_time=0.1, max_command=0.5 * largest)[0]
    event, event_se, energy, energy_se = simulate(model, solver.cache.sampled(1.0, 0.1),
                                                  clipped.policy, seed=5)
    result = clipped.result
    assert abs(event - result.p1_clipped) <= 4 * event_se
    assert abs(energy - result.energy_clipped) <= 4 * energy_se
    assert result.p1 - event > 4 * event_se


def _box(policy, x0, shares):
    """Per-input limits: the given shares of each input's largest command from x0."""
    largest = np.max([np.abs(policy.command(k, x0)) for k in range(policy.steps)], axis=0)
    return tuple(float(share * value) for share, value in zip(shares, largest))


def test_per_input_limits_match_their_evaluation():
    # Two inputs, a box tight on the first and loose on the second: the multiplier
    # saturates at the first input's limit, along the command direction.
    model = planar()
    free, solver = answer(model, p1=0.85, sample_time=0.1)
    limits = _box(free.policy, model.x0, (0.4, 2.0))
    clipped = answer(model, p1=0.85, sample_time=0.1, max_command=limits)[0]
    event, event_se, energy, energy_se = simulate(model, solver.cache.sampled(1.5, 0.1),
                                                  clipped.policy, seed=11)
    result = clipped.result
    assert result.max_command == limits
    assert abs(event - result.p1_clipped) <= 4 * event_se
    assert abs(energy - result.energy_clipped) <= 4 * energy_se
    assert result.p1 - event > 4 * event_se
