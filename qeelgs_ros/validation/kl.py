"""
Check 3: the KL-energy identity (Proposition 1), estimated by Girsanov's likelihood ratio.

Continuous: the mean log-likelihood ratio of the fine-grid paths of check 2
estimates ``D_KL(P_u || P_0)``, to be compared with ``E(u*) = E_min``.
Sampled: on the chain the reference is the chain's metric
``1/2 sum U^T M_d U``, since the continuous and the chain energies of a ZOH
input differ in general.
"""

import numpy as np

from . import continuous, halfspace
from .outcome import statistical
from .progress import Tracker
from .request import check_paths, DEFAULT_PATHS
from ..simulation import LOG_LIKELIHOOD_RATIO

__all__ = ['check_kl', 'cost', 'NUMBER', 'run', 'SEED_KEY', 'TITLE']

NUMBER = 3
TITLE = 'KL-energy identity (Proposition 1)'
#: No streams of its own: the simulations of checks 2 (continuous) and 1 (sampled) are reused.
SEED_KEY = None


def cost(setup, chosen, fine_steps):
    """Path-steps per path this check simulates beyond what checks 1 and 2 share with it."""
    return ((0 if halfspace.NUMBER in chosen else 2 * setup.steps)
            + (0 if continuous.NUMBER in chosen else fine_steps))


def check_kl(setup, paths=DEFAULT_PATHS, seed=0, control=None, progress=None, should_stop=None,
             cache=None):
    """
    Check 3: the Girsanov estimate of ``D_KL(P_u || P_0)`` against the energy.

    Continuous: the mean log-likelihood ratio of the fine-grid paths under u*
    against ``E_min = E(u*)`` (Proposition 1; with an effort weight R the energy
    is not a KL, and the fine chain's KL is the reference instead).  Sampled:
    the chain's log-likelihood ratio under the ZOH plan against the plan's
    discrete-metric energy ``1/2 sum_k U_k^T M_d U_k``, and under Theorem 2's
    sequence against its closed form ``E_discrete``.

    Parameters
    ----------
    setup, paths, seed, control, progress, should_stop, cache
        As for :func:`.continuous.check_continuous`.

    Returns
    -------
    list of Check
        'kl_continuous', 'kl_sampled_chain', 'kl_discrete_plan'.

    """
    paths = check_paths(paths)
    grid = continuous.grid_for(setup, paths, control, cache)
    cached = cache is not None and control is None and cache.continuous is not None
    planned = sum(1 for run in ('plan', 'discrete_plan')
                  if cache is None or getattr(cache, run) is None)
    tracker = Tracker(progress, paths * ((0 if cached else grid.steps) + planned * setup.steps))
    result = continuous.continuous_simulation(setup, paths, seed, grid, control, cache, tracker,
                                              should_stop)
    llr = result[LOG_LIKELIHOOD_RATIO]
    energy = setup.energy
    if setup.model.R is None:
        expected = energy.e_min
        text = (f'mean Girsanov log-likelihood ratio of {paths} fine-grid paths (K = '
                f'{grid.steps}) under u* against E_min = E(u*); the fine chain KL is '
                f'{grid.kl:.8g} (grid bias <= {grid.bias_kl:.1e})')
    else:
        expected = grid.kl
        text = ('the effort weight R replaces M = B^T Sigma^-1 B, so E(u) is not a KL '
                f'divergence (E_min = {energy.e_min:.6g}); compared with the fine chain KL')
    checks = [statistical('kl_continuous', NUMBER, llr, expected, text)]

    plan_run = halfspace.plan_simulation(setup, paths, seed, cache, tracker, should_stop)
    plan = plan_run.plan
    sampled = setup.solver.cache.sampled(setup.model.horizon, setup.sample_time)
    weight = sampled.chain_effort.weight
    discrete = 0.5 * float(np.einsum('ki,ij,kj->', plan.u, weight, plan.u))
    ratio = discrete / plan.energy if plan.energy > 0 else 1.0
    checks.append(statistical(
        'kl_sampled_chain', NUMBER, plan_run.result[LOG_LIKELIHOOD_RATIO], discrete,
        f'chain log-likelihood ratio under the ZOH plan against 1/2 sum U^T M_d U; the same '
        f'input costs 1/2 sum dt U^T M U = {plan.energy:.8g} in continuous time '
        f'(ratio {ratio:.6g})'))
    simulated = halfspace.discrete_plan_simulation(setup, paths, seed, cache, tracker,
                                                   should_stop).result
    checks.append(statistical(
        'kl_discrete_plan', NUMBER, simulated[LOG_LIKELIHOOD_RATIO], energy.e_min_discrete,
        'chain log-likelihood ratio under the sequence of Theorem 2 against its closed form '
        f'E_discrete = {energy.e_min_discrete:.8g} (E_min = {energy.e_min:.8g}, '
        f'E_zoh = {energy.e_min_zoh:.8g})'))
    return checks


def run(setup, paths, seed, progress=None, should_stop=None, cache=None):
    """Run this check as part of a validation (:func:`.run.run_validation`)."""
    return check_kl(setup, paths, seed, progress=progress, should_stop=should_stop, cache=cache)
