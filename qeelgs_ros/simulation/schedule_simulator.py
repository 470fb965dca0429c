"""
Paths of a piecewise-constant plant, for Monte Carlo checks.

:func:`simulate_zoh_schedule` steps the exact time-varying ZOH chain of a
``SampledSchedule`` item by item (a run's ``A_d``, ``B_d``, ``Sigma_d`` for its
``count`` steps, a straddling step's own), as :func:`.simulator.simulate_zoh`
steps a constant chain.  :func:`simulate_schedule` takes a continuous input:
each segment is stepped on its own fine grid ``h_k = d_k / n_k`` (so no step
crosses a boundary) with the exact noise of the step,

    x_{j+1} = e^{A_k h} x_j + Gamma_k(h) B_k u(t_j + h/2) + xi_j,   xi_j ~ N(0, Sigma_d,k),

and the input held at its midpoint value over the step (an error of order
``h^2`` in the mean, far below the standard errors of a Monte Carlo run at
the default step).  All paths are stepped together, from one ``PCG64`` stream.
"""

import math

import numpy as np

from .simulator import simulate_pieces
from ..engine.discretize import discretize_zoh
from ..engine.inputs import as_count, as_scalar
from ..engine.schedule_gramians import RunItem

__all__ = ['chain_items', 'simulate_schedule', 'simulate_zoh_schedule']


def chain_items(sampled):
    """
    Return the time-varying chain of a ``SampledSchedule`` as ``(A_d, B_d, Sigma_d, count)``.

    In time order; the counts add up to the number of steps N.
    """
    items = []
    for item in sampled.items:
        if isinstance(item, RunItem):
            chain = item.gramians.chain
            items.append((chain.A_d, chain.B_d, chain.Sigma_d, item.count))
        else:
            items.append((item.A_d, item.B_d, item.Sigma_d_factor.matrix, 1))
    return items


def simulate_zoh_schedule(sampled, inputs, paths, seed=0, statistics=None, **options):
    """
    Simulate a ZOH sequence on the time-varying chain of a schedule; see ``simulate``.

    Parameters
    ----------
    sampled : SampledSchedule
        The chain (``ScheduleGramians.sampled``); a constant plant's has one run.
    inputs, paths, seed, statistics
        As for :func:`.simulator.simulate_zoh` (``inputs`` of shape (N, m)).
    **options
        Passed to :func:`.simulator.simulate_pieces`.

    Returns
    -------
    SimulationResult

    """
    inputs = np.asarray(inputs, dtype=float)
    items = chain_items(sampled)
    drift, start = [], 0
    for _, B_d, _, count in items:
        drift.append(inputs[start:start + count] @ B_d.T)
        start += count
    pieces = [(A_d, Sigma_d, count) for A_d, _, Sigma_d, count in items]
    return simulate_pieces(pieces, np.vstack(drift), paths, seed=seed, statistics=statistics,
                           **options)


def simulate_schedule(schedule, paths, seed=0, control=None, x0=None, max_step=None):
    """
    Return terminal states ``X_T`` of independent paths of a schedule.

    Parameters
    ----------
    schedule : Schedule
        The plant.
    paths : int
        Number of paths.
    seed : int
        Seed of the noise (``SeedSequence(seed)``).
    control : object with ``at(times) -> ndarray (k, m)``, optional
        The input (e.g. a :class:`~qeelgs_ros.engine.schedule_control.ScheduleControl`);
        none by default.
    x0 : array_like, shape (n,), optional
        Initial state (zero by default).
    max_step : float, optional
        Largest fine step [s] (default ``T / 1000``).

    Returns
    -------
    ndarray, shape (paths, n)

    """
    paths = as_count('paths', paths)
    n = schedule.state_dim
    horizon = schedule.horizon
    max_step = horizon / 1000.0 if max_step is None else as_scalar(
        'max_step', max_step, positive=True, allow_zero=False)
    generator = np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed)))
    state = np.zeros((paths, n))
    if x0 is not None:
        state += np.asarray(x0, dtype=float)
    for start, segment in zip(schedule.boundaries, schedule.segments):
        count = max(1, math.ceil(segment.duration / max_step))
        step = segment.duration / count
        chain = discretize_zoh(segment.A, segment.B, segment.Sigma, step)
        noise_root = chain.Sigma_d_factor.root
        drifts = np.zeros((count, n))
        if control is not None:
            middles = start + (np.arange(count) + 0.5) * step
            drifts = control.at(middles) @ chain.B_d.T
        for drift in drifts:
            noise = generator.standard_normal((paths, noise_root.shape[1]))
            state = state @ chain.A_d.T + drift + noise @ noise_root.T
    return state
