"""
What the checks share: simulating ZOH inputs on the chain, and a cache of simulations.

Checks 1 and 3 (and the report's histogram) need the same simulations; a
:class:`SimulationCache` passed to them runs each one once per validation.
"""

from dataclasses import dataclass
from typing import Optional

import numpy as np

from .. import simulation
from ..simulation import HistogramRequest, SimulationResult

__all__ = ['cached', 'costates', 'histogram_edges', 'PlannedRun', 'SimulationCache',
           'simulate_inputs']


@dataclass(frozen=True)
class PlannedRun:
    """A plan of the engine and its simulation."""

    plan: object
    result: SimulationResult


@dataclass
class SimulationCache:
    """
    Simulations and curves shared by the checks of one validation (None until computed).

    Attributes
    ----------
    plan, discrete_plan : PlannedRun or None
        The optimal ZOH plan (metric 'zoh') and Theorem 2's sequence (metric 'discrete').
    baseline : SimulationResult or None
        No control.
    continuous : SimulationResult or None
        The matched filter on the fine grid (checks 2 and 3).
    grid : FineGrid or None
    sampling : SamplingCurve or None
    feedback : ClosedLoopRun or None
        The engine's feedback policy in the closed loop (check 8).

    """

    plan: Optional[PlannedRun] = None
    discrete_plan: Optional[PlannedRun] = None
    baseline: Optional[SimulationResult] = None
    continuous: Optional[SimulationResult] = None
    grid: Optional[object] = None
    sampling: Optional[object] = None
    feedback: Optional[object] = None

    def histograms(self):
        """``{'plan', 'baseline'}`` histograms of ``w^T X_T``, or None before check 1."""
        if self.plan is None or self.baseline is None:
            return None
        return {'plan': self.plan.result.histograms['y'],
                'baseline': self.baseline.histograms['y']}


def cached(cache, name, compute):
    """
    Return ``cache.<name>``, computed by ``compute()`` and stored on first use.

    Parameters
    ----------
    cache : SimulationCache or None
        None: always compute, store nothing.
    name : str
        A field of :class:`SimulationCache`.
    compute : callable
        ``compute()`` returns the value.

    """
    if cache is not None and getattr(cache, name) is not None:
        return getattr(cache, name)
    value = compute()
    if cache is not None:
        setattr(cache, name, value)
    return value


def histogram_edges(setup, bins=120):
    """Bins of ``w^T X_T`` covering both terminal laws, five standard deviations wide."""
    shift = setup.energy.shift
    low = min(setup.mean0, setup.mean0 + shift) - 5.0 * setup.sd
    high = max(setup.mean0, setup.mean0 + shift) + 5.0 * setup.sd
    return np.linspace(low, high, bins + 1)


def costates(transition, w, steps):
    """Rows ``g_k = (A_d^T)^{N-1-k} w`` by the backward recursion, shape (N, n)."""
    rows = np.empty((steps, len(w)))
    g = np.asarray(w, dtype=float)
    for k in range(steps - 1, -1, -1):
        rows[k] = g
        g = transition.T @ g
    return rows


def simulate_inputs(setup, inputs, paths, seed, tracker, should_stop, log_likelihood=False,
                    primary=True, statistics=None):
    """
    Simulate ZOH ``inputs`` on the setup's chain, with the histogram of ``w^T X_T``.

    The chain is the solver's sampled one, stepped item by item: for a schedule
    of segments each run's and each straddling step's own ``A_d``, ``B_d``, ``Sigma_d``.

    Parameters
    ----------
    setup : ValidationSetup
        The request; its chain, event and initial state are simulated.
    inputs : ndarray, shape (N, m)
        ZOH inputs ``U_k``.
    paths : int
        Number of paths.
    seed : numpy.random.SeedSequence
        The stream of this simulation.
    tracker : Tracker or None
        Told the cost ``paths * N``.
    should_stop : callable or None
        Checked between chunks; raises :class:`Stopped`.
    log_likelihood : bool
        Also estimate the log-likelihood ratio.
    primary : bool
        Whether the running estimate is this simulation's (see :class:`Tracker`).
    statistics : mapping of str to callable, optional
        The halfspace event as 'event' by default.

    Returns
    -------
    SimulationResult

    """
    model = setup.model
    cost = paths * setup.steps
    if statistics is None:
        statistics = {'event': simulation.halfspace(model.w, model.threshold)}
    histograms = {'y': HistogramRequest(simulation.projection(model.w), histogram_edges(setup))}
    result = simulation.simulate_zoh_schedule(
        setup.sampled, inputs, paths, seed=seed, statistics=statistics, histograms=histograms,
        x0=model.x0, P0=model.P0, log_likelihood=log_likelihood,
        progress=tracker.simulation(cost, primary) if tracker else None, should_stop=should_stop)
    if tracker:
        tracker.advance(cost)
    return result
