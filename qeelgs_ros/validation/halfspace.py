"""
Check 1: the halfspace probability under the ZOH plans and without control.

The optimal ZOH plans of both metrics are simulated on the exact sampled
chain (``A_d``, ``B_d``, ``Sigma_d`` from the solver's cache): ``P(w^T X_T >= a)``
must be p1, and p0 without control; the quantile gap of the estimates must be
the planned one.  The three simulations are shared with check 3 and the
report through a :class:`~.simulations.SimulationCache`.
"""

import math

import numpy as np
from scipy.special import ndtri

from .outcome import paths_for_events, statistical
from .progress import Tracker
from .request import check_paths, DEFAULT_PATHS, seed_sequence
from .simulations import cached, PlannedRun, simulate_inputs
from ..simulation import Estimate

__all__ = ['baseline_simulation', 'check_halfspace', 'cost', 'discrete_plan_simulation',
           'implied_energy', 'NUMBER', 'plan_simulation', 'quantile_gap_estimate', 'run',
           'SEED_KEY', 'TITLE']

NUMBER = 1
TITLE = 'halfspace probability under the ZOH plan and without control'
#: Spawn key of this check's streams; below it PLAN_KEY, BASELINE_KEY, DISCRETE_PLAN_KEY.
SEED_KEY = 1
PLAN_KEY, BASELINE_KEY, DISCRETE_PLAN_KEY = 0, 1, 2
#: Simulations of N steps per path.
SIMULATIONS = 3


def cost(setup, chosen, fine_steps):
    """Path-steps per path this check simulates."""
    return SIMULATIONS * setup.steps


def _density(z):
    return math.exp(-0.5 * z * z) / math.sqrt(2.0 * math.pi)


def quantile_gap_estimate(p1_estimate, p0_estimate):
    """
    Estimate the quantile gap ``Phi^-1(p1) - Phi^-1(p0)`` from two independent proportions.

    Delta method: ``SE^2 = SE_1^2 / phi(z_1)^2 + SE_0^2 / phi(z_0)^2``.

    Returns
    -------
    Estimate

    """
    z1, z0 = float(ndtri(p1_estimate.value)), float(ndtri(p0_estimate.value))
    paths = min(p1_estimate.paths, p0_estimate.paths)
    if not (math.isfinite(z1) and math.isfinite(z0)):
        return Estimate(z1 - z0, math.inf, paths)
    se = math.hypot(p1_estimate.se / _density(z1), p0_estimate.se / _density(z0))
    return Estimate(z1 - z0, se, paths)


def implied_energy(gap, r2):
    """
    Return the energy the equality assigns to an estimated quantile gap, with its SE.

    ``E = gap^2 / (2 R^2)`` and, by the delta method, ``SE_E = |gap| SE_gap / R^2``.

    Returns
    -------
    Estimate

    """
    return Estimate(0.5 * gap.value ** 2 / r2, abs(gap.value) * gap.se / r2, gap.paths)


def plan_simulation(setup, paths, seed, cache, tracker, should_stop):
    """Return the :class:`PlannedRun` of the engine's ZOH plan (with the likelihood ratio)."""
    def compute():
        plan = setup.solver.plan(**setup.probabilities)
        stream = seed_sequence(seed, SEED_KEY, PLAN_KEY)
        return PlannedRun(plan, simulate_inputs(setup, plan.u, paths, stream, tracker,
                                                should_stop, log_likelihood=True))
    return cached(cache, 'plan', compute)


def baseline_simulation(setup, paths, seed, cache, tracker, should_stop):
    """Return the :class:`SimulationResult` without control."""
    zero = np.zeros((setup.steps, setup.model.input_dim))
    stream = seed_sequence(seed, SEED_KEY, BASELINE_KEY)
    return cached(cache, 'baseline', lambda: simulate_inputs(
        setup, zero, paths, stream, tracker, should_stop, primary=False))


def discrete_plan_simulation(setup, paths, seed, cache, tracker, should_stop):
    """Return the :class:`PlannedRun` of Theorem 2's sequence (metric ``1/2 sum U^T M_d U``)."""
    def compute():
        plan = setup.solver.plan(mode='discrete', **setup.probabilities)
        stream = seed_sequence(seed, SEED_KEY, DISCRETE_PLAN_KEY)
        return PlannedRun(plan, simulate_inputs(setup, plan.u, paths, stream, tracker,
                                                should_stop, log_likelihood=True,
                                                primary=False))
    return cached(cache, 'discrete_plan', compute)


def check_halfspace(setup, paths=DEFAULT_PATHS, seed=0, inputs=None, progress=None,
                    should_stop=None, cache=None):
    """
    Check 1: ``P(w^T X_T >= a)`` on the simulated chain under the plan and without control.

    Simulates ``X_{k+1} = A_d X_k + B_d U_k + xi_k`` with the optimal ZOH plan U
    (``solver.plan``, metric 'zoh'), with Theorem 2's sequence (metric
    'discrete') and with ``U = 0``; each proportion must lie within
    ``SE_MULTIPLE`` binomial SE of p1 (p0 without control).  The quantile gap of
    the estimates is compared with the planned one, and the energy it implies
    with ``E_min``.

    Parameters
    ----------
    setup : ValidationSetup
        The request (:func:`prepare`).
    paths : int
        Paths per simulation.
    seed : int
        Root seed; this check draws from its own streams.
    inputs : ndarray, shape (N, m), optional
        Simulate this sequence instead of the engine's plan (e.g. a deliberately
        wrong one: the check must then fail).
    progress : callable, optional
        ``progress(fraction, estimate, se)`` within this check.
    should_stop : callable, optional
        Checked between chunks; raises :class:`Stopped`.
    cache : SimulationCache, optional
        Shares the simulations with check 3 and the report.

    Returns
    -------
    list of Check
        'halfspace_plan', 'halfspace_discrete_plan', 'halfspace_no_control',
        'halfspace_quantile_gap'.

    """
    paths = check_paths(paths)
    tracker = Tracker(progress, SIMULATIONS * paths * setup.steps)
    if inputs is None:
        planned = plan_simulation(setup, paths, seed, cache, tracker, should_stop).result
        source = 'optimal ZOH plan'
    else:
        inputs = np.asarray(inputs, dtype=float).reshape(setup.steps, setup.model.input_dim)
        planned = simulate_inputs(setup, inputs, paths, seed_sequence(seed, SEED_KEY, PLAN_KEY),
                                  tracker, should_stop)
        source = 'the given input sequence'
    discrete = discrete_plan_simulation(setup, paths, seed, cache, tracker, should_stop).result
    baseline = baseline_simulation(setup, paths, seed, cache, tracker, should_stop)
    dt, steps = setup.sample_time, setup.steps
    where = f'{paths} paths of the exact chain, dt = {dt:.6g} s, N = {steps}'
    energy = setup.energy
    gap = quantile_gap_estimate(planned['event'], baseline['event'])
    implied = implied_energy(gap, energy.r2)
    relative = abs(implied.value - energy.e_min) / energy.e_min if energy.e_min > 0 else 0.0
    return [
        statistical('halfspace_plan', NUMBER, planned['event'], setup.target,
                    f'P(w^T X_T >= a) under the {source}; {where}'),
        statistical('halfspace_discrete_plan', NUMBER, discrete['event'], setup.target,
                    f'P(w^T X_T >= a) under the optimal sequence of the chain metric '
                    f'(Theorem 2); {where}'),
        statistical('halfspace_no_control', NUMBER, baseline['event'], setup.baseline,
                    f'P(w^T X_T >= a) with U = 0; {where}'),
        statistical('halfspace_quantile_gap', NUMBER, gap, energy.z_gap,
                    'Phi^-1(p1_hat) - Phi^-1(p0_hat) against the planned quantile shift '
                    f'(delta-method SE); implied energy gap^2 / (2 R_T^2) = '
                    f'{implied.value:.8g} +- {implied.se:.2g} against E_min = '
                    f'{energy.e_min:.8g} (relative deviation {relative:.2e})',
                    paths_needed=paths_for_events(setup.target, setup.baseline)),
    ]


def run(setup, paths, seed, progress=None, should_stop=None, cache=None):
    """Run this check as part of a validation (:func:`.run.run_validation`)."""
    return check_halfspace(setup, paths, seed, progress=progress, should_stop=should_stop,
                           cache=cache)
