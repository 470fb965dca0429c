"""
Check 7: the sampled energies against the continuous minimum, over a range of sample times.

``E_zoh(dt) >= E_min`` (ZOH inputs are a subset of L^2), monotone on nested
grids, and ``E_discrete(dt) <= E_zoh(dt)`` (data processing), with the
paper's rule of thumb ``dt <= 0.2 / ||A||`` marked.  Deterministic.
"""

from dataclasses import dataclass
import math

import numpy as np

from .outcome import Check, ENERGY_RTOL
from .simulations import cached

__all__ = ['check_sampling', 'cost', 'NUMBER', 'RULE_OF_THUMB', 'run', 'SAMPLING_STEPS',
           'sampling_curve', 'SamplingCurve', 'SEED_KEY', 'TITLE']

NUMBER = 7
TITLE = 'sampling: E_zoh(dt) and E_discrete(dt) against E_min'
#: Deterministic: no random streams.
SEED_KEY = None
#: Numbers of steps T / dt of the sampling curve.
SAMPLING_STEPS = (1, 2, 3, 4, 5, 8, 10, 16, 20, 25, 40, 50, 80, 100, 200, 500, 1000)
#: The paper's sampling rule of thumb ``dt <= RULE_OF_THUMB / ||A||``.
RULE_OF_THUMB = 0.2


def cost(setup, chosen, fine_steps):
    """Path-step equivalent per path of this check (no simulation: a small share)."""
    return 0.02 * setup.steps


@dataclass(frozen=True)
class SamplingCurve:
    """
    Sampled minimal energies against the sample time.

    Attributes
    ----------
    sample_times : ndarray, shape (k,)
        dt = T / N [s], decreasing.
    steps : ndarray of int, shape (k,)
    zoh, discrete : ndarray, shape (k,)
        ``E_zoh(dt)`` (continuous energy of ZOH inputs) and ``E_discrete(dt)``
        (the chain's KL metric).
    e_min : float
        Continuous ``E_min``.
    rule : float
        ``RULE_OF_THUMB / ||A||_2`` [s] (inf for A = 0).
    rule_steps : int
        Smallest N with ``T / N <= rule``.

    """

    sample_times: np.ndarray
    steps: np.ndarray
    zoh: np.ndarray
    discrete: np.ndarray
    e_min: float
    rule: float
    rule_steps: int

    def at_steps(self, steps):
        """``(E_zoh, E_discrete)`` at N steps."""
        index = int(np.flatnonzero(self.steps == steps)[0])
        return float(self.zoh[index]), float(self.discrete[index])


def sampling_curve(setup, steps=SAMPLING_STEPS):
    """
    ``E_zoh(T/N)`` and ``E_discrete(T/N)`` for N in ``steps`` and at the rule of thumb.

    Returns
    -------
    SamplingCurve

    """
    model = setup.model
    horizon = model.horizon
    norm = float(np.linalg.norm(model.A, 2))
    rule = RULE_OF_THUMB / norm if norm > 0 else math.inf
    rule_steps = max(1, math.ceil(horizon / rule - 1e-9)) if math.isfinite(rule) else 1
    grid = sorted({int(s) for s in steps} | {rule_steps, setup.steps})
    zoh, discrete = [], []
    for count in grid:
        result = setup.solver.with_model(model.replace(sample_time=horizon / count)).min_energy(
            **setup.probabilities)
        zoh.append(result.e_min_zoh)
        discrete.append(result.e_min_discrete)
    return SamplingCurve(sample_times=horizon / np.array(grid, dtype=float),
                         steps=np.array(grid), zoh=np.array(zoh), discrete=np.array(discrete),
                         e_min=setup.energy.e_min, rule=rule, rule_steps=rule_steps)


def check_sampling(setup, curve=None):
    """
    Check 7: the sampled energies against ``E_min`` and the paper's rule of thumb.

    Theorems tested: ZOH inputs are a subset of L^2, so ``E_zoh(dt) >= E_min``;
    nested grids (N divides N') give ``E_zoh(T/N') <= E_zoh(T/N)``; and by data
    processing the chain's KL of an input never exceeds its continuous KL, so
    ``E_discrete(dt) <= E_zoh(dt)`` when the effort is ``M = B^T Sigma^-1 B``.

    Returns
    -------
    list of Check
        'sampling_zoh' (value: ``E_zoh / E_min`` at the rule of thumb), 'sampling_discrete'
        (value: the largest ``E_discrete / E_zoh``).

    """
    curve = curve or sampling_curve(setup)
    e_min = curve.e_min
    if not e_min > 0:
        return [Check('sampling_zoh', True, 1.0, 1.0, number=NUMBER, relation='>=',
                      detail='p1 = p0: every energy is zero')]
    ratios = curve.zoh / e_min
    above = bool(np.all(ratios >= 1.0 - ENERGY_RTOL))
    nested = all(curve.zoh[j] <= curve.zoh[i] * (1.0 + ENERGY_RTOL)
                 for i, a in enumerate(curve.steps) for j, b in enumerate(curve.steps)
                 if b > a and b % a == 0)
    finest = float(ratios[-1])
    rule_zoh, rule_discrete = curve.at_steps(curve.rule_steps)
    rule_ratio = rule_zoh / e_min
    exceeding = curve.sample_times[ratios > 1.05]
    five = (f'the ZOH energy first exceeds E_min by 5 % at dt = {exceeding.min():.3g} s'
            if exceeding.size else 'the ZOH energy stays within 5 % of E_min on this range')
    rule_dt = curve.sample_times[np.flatnonzero(curve.steps == curve.rule_steps)[0]]
    detail = (f'rule of thumb dt <= 0.2/||A|| = {curve.rule:.4g} s (used dt = {rule_dt:.4g} s): '
              f'E_zoh/E_min = {rule_ratio:.6f}, E_discrete/E_min = {rule_discrete / e_min:.6f}; '
              f'the continuous formula under-estimates the sampled energy, never over-estimates '
              f'it; {five}; finest dt = {curve.sample_times[-1]:.3g} s: ratio {finest:.8f}; '
              f'E_zoh >= E_min: {above}, nested grids monotone: {nested}')
    checks = [Check('sampling_zoh', bool(above and nested and finest - 1.0 < 1e-3), rule_ratio,
                    1.0, number=NUMBER, relation='>=', detail=detail)]
    if setup.model.R is None:
        largest = float(np.max(curve.discrete / curve.zoh))
        below = float(np.min(curve.discrete / e_min))
        checks.append(Check(
            'sampling_discrete', bool(largest <= 1.0 + 1e-9), largest, 1.0, number=NUMBER,
            relation='<=',
            detail=(f'largest E_discrete/E_zoh over {len(curve.steps)} sample times (data '
                    f'processing: the chain KL of an input is at most its continuous KL); '
                    f'smallest E_discrete/E_min = {below:.6f}'
                    + (' (the chain KL falls below E_min)' if below < 1.0 - 1e-6 else ''))))
    else:
        checks.append(Check('sampling_discrete', True, math.nan, 1.0, number=NUMBER, relation='<=',
                            detail='not applicable: with an effort weight R the two discrete '
                                   'energies are in different metrics'))
    return checks


def run(setup, paths, seed, progress=None, should_stop=None, cache=None):
    """Run this check as part of a validation (:func:`.run.run_validation`)."""
    return check_sampling(setup, cached(cache, 'sampling', lambda: sampling_curve(setup)))
