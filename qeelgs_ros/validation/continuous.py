"""
Check 2: the continuous matched filter ``u*(t)``, simulated on a fine grid, reaches p1.

The noise is exact per fine step (``Sigma_h``); the input's response per step
is Simpson's rule on ``u*`` (:func:`..simulation.continuous_drift`).  The grid
is refined by :func:`fine_grid` until its bias is below ``BIAS_FRACTION``
standard errors; check 3 reuses the grid and the simulation.
"""

from dataclasses import dataclass, replace
import math

import numpy as np
from scipy.special import ndtr

from .outcome import statistical
from .progress import Tracker
from .request import check_paths, DEFAULT_PATHS, seed_sequence
from .simulations import cached
from .. import simulation

__all__ = ['BIAS_FRACTION', 'check_continuous', 'continuous_simulation', 'cost', 'fine_grid',
           'FineGrid', 'grid_for', 'MAX_FINE_STEPS', 'MIN_FINE_STEPS', 'NUMBER', 'run',
           'SEED_KEY', 'TITLE']

NUMBER = 2
TITLE = 'continuous matched filter on a fine grid'
SEED_KEY = 2
#: Fine grid of checks 2 and 3: refined until the estimated bias is below this many SE.
BIAS_FRACTION = 0.1
MIN_FINE_STEPS = 16
MAX_FINE_STEPS = 1 << 15


def cost(setup, chosen, fine_steps):
    """Path-steps per path this check simulates."""
    return fine_steps


@dataclass(frozen=True)
class FineGrid:
    """
    The continuous control discretized exactly in the noise, by Simpson in the input.

    Attributes
    ----------
    steps : int
        K fine steps of ``h = T / K``.
    chain : Discretization
        The exact chain of h (from the solver's cache).
    drift : ndarray, shape (K, n)
        Per-step responses to ``u*(t)`` (:func:`..simulation.continuous_drift`).
    probability : float
        ``Phi(z0 + delta_K / sqrt(v))`` predicted for this grid.
    kl : float
        The fine chain's KL divergence: the exact mean of the estimator of check 3.
    bias_probability, bias_kl : float
        Change from K/2 to K steps: an upper estimate of the remaining grid bias.

    """

    steps: int
    chain: object
    drift: np.ndarray
    probability: float
    kl: float
    bias_probability: float = math.inf
    bias_kl: float = math.inf


def _grid_of(setup, control, steps):
    """Return the :class:`FineGrid` of K = ``steps`` (biases unknown)."""
    model = setup.model
    horizon = model.horizon
    chain = setup.solver.cache.sampled(horizon, horizon / steps).chain
    drift = simulation.continuous_drift(control.at, model.A, model.B, chain.A_d, horizon, steps)
    shift = float(model.w @ simulation.mean_shift(chain.A_d, drift))
    probability = float(ndtr(setup.baseline.z + shift / setup.sd))
    return FineGrid(steps=steps, chain=chain, drift=drift, probability=probability,
                    kl=simulation.chain_kl(chain.Sigma_d, drift))


def fine_grid(setup, paths=DEFAULT_PATHS, control=None):
    """
    Refine the grid of checks 2 and 3 until its bias is below ``BIAS_FRACTION`` SE.

    K doubles from ``max(N, MIN_FINE_STEPS)`` until both the predicted
    probability and the chain KL change by less than ``BIAS_FRACTION`` times
    their SE at ``paths`` paths (binomial ``sqrt(p1 q1 / paths)``,
    ``sqrt(2 KL / paths)``), or K reaches ``MAX_FINE_STEPS``.

    Parameters
    ----------
    setup : ValidationSetup
        The request (:func:`.request.prepare`).
    paths : int
        Paths of the simulation the bias is compared with.
    control : object with ``at(times)``, optional
        The continuous input; ``solver.matched_filter`` by default.

    Returns
    -------
    FineGrid

    """
    if control is None:
        control = setup.solver.matched_filter(**setup.probabilities)
    se_p = math.sqrt(setup.target.p * setup.target.q / paths)
    previous = _grid_of(setup, control, max(setup.steps, MIN_FINE_STEPS))
    while True:
        current = _grid_of(setup, control, 2 * previous.steps)
        bias_p = abs(current.probability - previous.probability)
        bias_kl = abs(current.kl - previous.kl)
        se_kl = math.sqrt(2.0 * max(current.kl, 0.0) / paths)
        # With an effort weight R the fine chain's KL is itself the reference of check 3.
        kl_converged = setup.model.R is not None or bias_kl <= BIAS_FRACTION * se_kl
        if (bias_p <= BIAS_FRACTION * se_p and kl_converged) or current.steps >= MAX_FINE_STEPS:
            return replace(current, bias_probability=bias_p, bias_kl=bias_kl)
        previous = current


def grid_for(setup, paths, control, cache):
    """Return the fine grid of ``control``; the matched filter's is kept in ``cache``."""
    if control is not None:
        return fine_grid(setup, paths, control)
    return cached(cache, 'grid', lambda: fine_grid(setup, paths))


def continuous_simulation(setup, paths, seed, grid, control, cache, tracker, should_stop):
    """Simulate the continuous control on its fine grid: the event and the likelihood ratio."""
    model = setup.model
    cost = paths * grid.steps

    def compute():
        result = simulation.simulate(
            grid.chain.A_d, grid.chain.Sigma_d, grid.drift, paths,
            seed=seed_sequence(seed, SEED_KEY),
            statistics={'event': simulation.halfspace(model.w, model.threshold)}, x0=model.x0,
            P0=model.P0, log_likelihood=True,
            progress=tracker.simulation(cost) if tracker else None, should_stop=should_stop)
        if tracker:
            tracker.advance(cost)
        return result
    # A replaced control is never cached: the cache holds the matched filter's paths.
    return cached(None if control is not None else cache, 'continuous', compute)


def check_continuous(setup, paths=DEFAULT_PATHS, seed=0, control=None, progress=None,
                     should_stop=None, cache=None):
    """
    Check 2: the continuous ``u*(t)`` simulated on a fine grid reaches p1.

    The input is evaluated by ``ContinuousControl.at``, with K chosen by
    :func:`fine_grid` so that the grid bias is below ``BIAS_FRACTION`` SE.

    Parameters
    ----------
    setup, paths, seed, progress, should_stop, cache
        As for :func:`.halfspace.check_halfspace`.
    control : object with ``at(times)``, optional
        Replaces the engine's matched filter (to show that a wrong one fails).

    Returns
    -------
    list of Check
        'continuous_plan'.

    """
    paths = check_paths(paths)
    grid = grid_for(setup, paths, control, cache)
    tracker = Tracker(progress, paths * grid.steps)
    result = continuous_simulation(setup, paths, seed, grid, control, cache, tracker, should_stop)
    h = setup.model.horizon / grid.steps
    return [statistical(
        'continuous_plan', NUMBER, result['event'], setup.target,
        f'P(w^T X_T >= a) under u*(t); {paths} paths, fine grid K = {grid.steps} '
        f'(h = {h:.3g} s), grid bias <= {grid.bias_probability:.1e}')]


def run(setup, paths, seed, progress=None, should_stop=None, cache=None):
    """Run this check as part of a validation (:func:`.run.run_validation`)."""
    return check_continuous(setup, paths, seed, progress=progress, should_stop=should_stop,
                            cache=cache)
