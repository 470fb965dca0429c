"""
Check 8: the closed loop on the sampled chain; the feedback policy reaches p1 at its energy.

The engine's sampled feedback policy (metric 'zoh') is run in the loop on the
exact chain ``X_{k+1} = A_d X_k + B_d U_k + xi_k``, every path commanded from
its own state at every sample (vectorized over paths, in bounded memory).
``P(w^T X_T >= a)`` must be p1 and the mean energy ``1/2 sum_k U_k^T (dt M) U_k``
must be ``e_min_feedback_zoh``, each within ``SE_MULTIPLE`` SE; where feedback
pays (``feedback_ratio < FEEDBACK_GAIN``) the energy must also lie below the
open-loop plan's ``e_min_zoh`` by more than ``SE_MULTIPLE`` SE.  Run by
default only when the model has a sample time: the policy acts at the samples.
"""

from dataclasses import dataclass
import math

import numpy as np

from .outcome import Check, paths_for_events, SE_MULTIPLE, statistical
from .request import check_paths, DEFAULT_PATHS, seed_sequence
from .simulations import cached
from .. import simulation
from ..simulation.closed_loop import ENERGY, simulate_feedback

__all__ = ['check_feedback', 'ClosedLoopRun', 'cost', 'feedback_answer', 'FEEDBACK_GAIN',
           'NUMBER', 'POLICY_COST', 'run', 'SEED_KEY', 'TITLE']

NUMBER = 8
TITLE = 'closed loop: the feedback policy on the sampled chain'
#: Spawn key of this check's stream (8 is taken by the report's trade-off points).
SEED_KEY = 10
#: The energy must lie below the open loop's where ``feedback_ratio`` is below this.
FEEDBACK_GAIN = 0.95
#: Cost of one closed-loop path-step relative to an open-loop one (the table lookup).
POLICY_COST = 3.0


def cost(setup, chosen, fine_steps):
    """Path-steps per path this check simulates (weighted by the policy's lookup)."""
    return POLICY_COST * setup.steps


def feedback_answer(setup, mode='zoh'):
    """
    Return the engine's closed-loop answer for the request (``ClosedLoop``: result and policy).

    Parameters
    ----------
    setup : ValidationSetup
        The request (:func:`.request.prepare`); its sample time sets the policy's steps.
    mode : {'zoh', 'discrete'}
        Metric of the policy.

    """
    solver = setup.solver
    cache = solver.cache
    horizon = setup.model.horizon
    # Imported on use: the closed-loop solvers (scipy.optimize) stay out of start-up.
    from ..engine.feedback import closed_loop
    return closed_loop(setup.model, cache.effort, cache.horizon(horizon), setup.target,
                       setup.baseline, sampled=cache.sampled(horizon, setup.sample_time),
                       mode=mode, metrics=(mode,))


@dataclass(frozen=True)
class ClosedLoopRun:
    """The engine's closed-loop answer and the simulation of its policy."""

    answer: object
    result: simulation.SimulationResult


@dataclass(frozen=True)
class _NoControl:
    """The policy of a target equal to the baseline: no command at all."""

    steps: int
    weight: np.ndarray

    def commands(self, k, states):
        return np.zeros((states.shape[0], self.weight.shape[0]))


def _simulate(setup, policy, paths, seed, progress, should_stop):
    model = setup.model
    if policy is None:
        m = model.input_dim
        policy = _NoControl(setup.steps, np.eye(m))
    return simulate_feedback(
        setup.chain, policy, paths, seed=seed_sequence(seed, SEED_KEY),
        statistics={'event': simulation.halfspace(model.w, model.threshold)}, x0=model.x0,
        P0=model.P0, progress=progress, should_stop=should_stop)


def check_feedback(setup, paths=DEFAULT_PATHS, seed=0, policy=None, progress=None,
                   should_stop=None, cache=None):
    """
    Check 8: event probability and energy of the closed loop under the engine's policy.

    Parameters
    ----------
    setup : ValidationSetup
        The request (:func:`.request.prepare`).
    paths : int
        Paths of the simulation.
    seed : int
        Root seed; this check draws from its own stream.
    policy : FeedbackPolicy, optional
        Simulate this policy instead of the engine's (e.g. a deliberately wrong
        one: the check must then fail); compared with the engine's figures.
    progress : callable, optional
        ``progress(fraction, estimate, se)`` within this check (estimate: p1).
    should_stop : callable, optional
        Checked between chunks; raises :class:`Stopped`.
    cache : SimulationCache, optional
        Keeps the run for the report (``cache.feedback``).

    Returns
    -------
    list of Check
        'feedback_probability', 'feedback_energy' and, when
        ``feedback_ratio < FEEDBACK_GAIN``, 'feedback_below_open_loop'.

    """
    paths = check_paths(paths)
    answer = feedback_answer(setup)
    figures = answer.result
    if policy is None:
        closed = cached(cache, 'feedback', lambda: ClosedLoopRun(answer, _simulate(
            setup, answer.policy, paths, seed, progress, should_stop)))
        source = "the engine's feedback policy"
    else:
        closed = ClosedLoopRun(answer, _simulate(setup, policy, paths, seed, progress,
                                                 should_stop))
        source = 'the given feedback policy'
    event, energy = closed.result['event'], closed.result[ENERGY]
    needed = paths_for_events(setup.target)
    where = (f'{paths} closed-loop paths of the exact chain, dt = {setup.sample_time:.6g} s, '
             f'N = {setup.steps}')
    # Without a policy (p1 = p0) nothing is commanded and the optimum is 0.
    optimum = figures.e_min_feedback_zoh if answer.policy is not None else 0.0
    grid_error = figures.e_min_feedback_zoh_grid_error or 0.0
    checks = [
        statistical('feedback_probability', NUMBER, event, setup.target,
                    f'P(w^T X_T >= a) under {source}; {where}'),
        statistical('feedback_energy', NUMBER, energy, optimum,
                    f'mean energy 1/2 sum_k U_k^T (dt M) U_k under {source} against the '
                    f'sampled optimum e_min_feedback_zoh (grid error {grid_error:.1e}; '
                    f'continuous e_min_feedback = {figures.e_min_feedback:.8g}, '
                    f'kl floor = {figures.kl_floor:.8g}); {where}', paths_needed=needed),
    ]
    if figures.feedback_ratio < FEEDBACK_GAIN:
        checks.append(_below_open_loop(energy, figures, needed))
    return checks


def _below_open_loop(energy, figures, needed):
    """'feedback_below_open_loop': ``e_min_zoh - energy > SE_MULTIPLE SE``."""
    margin = figures.e_min_zoh - energy.value
    required = SE_MULTIPLE * energy.se
    inconclusive = needed is not None and needed > energy.paths
    passed = math.isfinite(margin) and margin > required and not inconclusive
    detail = (f'open-loop plan energy e_min_zoh = {figures.e_min_zoh:.8g} minus the simulated '
              f'closed-loop energy, against {SE_MULTIPLE:g} SE (feedback_ratio = '
              f'{figures.feedback_ratio:.4g} < {FEEDBACK_GAIN:g})')
    if inconclusive:
        detail += f'; inconclusive: too few paths to decide; --paths {needed} would decide it'
    return Check(name='feedback_below_open_loop', passed=bool(passed), value=margin,
                 expected=required, se=energy.se, detail=detail, number=NUMBER, relation='>',
                 inconclusive=inconclusive, paths_needed=needed if inconclusive else None)


def run(setup, paths, seed, progress=None, should_stop=None, cache=None):
    """Run this check as part of a validation (:func:`.run.run_validation`)."""
    return check_feedback(setup, paths, seed, progress=progress, should_stop=should_stop,
                          cache=cache)
