"""
The sampled-data closed-loop optimum: an exact dynamic program on the predicted statistic.

On the ZOH chain ``X_{k+1} = A_d X_k + B_d U_k + xi_k`` the predicted terminal
statistic ``y_k = c_k^T X_k``, ``c_k = (A_d^T)^{N-k} w``, obeys

    y_{k+1} = y_k + r_k + eta_k,    r_k = g_k^T B_d U_k,   eta_k ~ N(0, g_k^T Sigma_d g_k),

with ``g_k = (A_d^T)^{N-1-k} w``.  The cheapest command with a given ``r_k``
is ``U_k = alpha_k gain g_k`` (``gain = M^+ B_d^T / dt`` for the ``zoh``
metric, ``M_d^+ B_d^T`` for the ``discrete`` one) at the cost
``r_k^2 / (2 b_k)``, ``b_k = g_k^T B_d gain g_k``.  With a multiplier lambda on
missing the event the Bellman recursion is

    V_N(y) = lambda 1{y < a},
    V_k(y) = min_z [ (z - y)^2 / (2 b_k) + E V_{k+1}(z + eta_k) ],

solved on a grid of ``z = (y - a) / s0``: the Gaussian expectation is the
exact hat-kernel convolution (:mod:`.feedback_grid`), the minimum a global
search over grid nodes refined by a parabola, the last step in closed form.
lambda is found by root finding so that the policy's own probability (a policy
evaluation alongside the recursion) is the target.  The only error is the
grid's, ``O(h^2)``; it is estimated by repeating on the grid of spacing 2h.
"""

from dataclasses import dataclass
import math
from typing import Optional

import numpy as np
import scipy.optimize
from scipy.special import ndtr

from .feedback_grid import cubic, cubic_rows, Grid, hat_kernel, smooth, Smoother, step_kernel
from .feedback_memo import array_key, Memo
from .feedback_minimize import minimize
from .feedback_root import family_root, local_root, residual_function

__all__ = ['at_start', 'backward', 'DpSolution', 'evaluate', 'search', 'smoothers', 'solve',
           'StatisticChain', 'Tables']


#: Relative accuracy of the probability the root finder achieves.
PROBABILITY_RTOL = 1e-10
#: First step of the secant method in ``log lambda``.
SECANT_STEP = 0.02
#: Secant steps after the Newton step from a coarser grid's root.
NEWTON_STEPS = 6
#: Largest ``steps * grid size`` of a policy table (two float tables of that size are kept).
MAX_TABLE = 40_000_000
#: Longest chain whose transition kernels are memoized (each step keeps a spectrum).
MEMO_STEPS = 1000
#: Transition kernels of the chains (they depend on the plant, dt and the grid alone);
#: one query uses three grids.
_KERNELS = Memo(6)


@dataclass(frozen=True)
class StatisticChain:
    """
    The 1-D chain of the predicted statistic in normalized units (``z = sign (y - a) / s0``).

    Attributes
    ----------
    gain : ndarray, shape (N,)
        ``b_k / s0^2`` (0 where the step cannot move y).
    variance : ndarray, shape (N,)
        ``g_k^T Sigma_d g_k / s0^2``; sums to 1.

    """

    gain: np.ndarray
    variance: np.ndarray

    @property
    def steps(self):
        """Return N."""
        return self.gain.size


@dataclass(frozen=True)
class Tables:
    """Backward tables of one multiplier: value, cost-to-go, miss and hit probabilities."""

    value: np.ndarray
    cost: np.ndarray
    miss: np.ndarray
    hit: np.ndarray
    alpha: Optional[np.ndarray]


def _last_step(grid, variance, lams):
    """Fields (value, cost, miss, hit) after the last step, shape (4, rows, size)."""
    points = grid.points
    if variance > 0.0:
        sd = math.sqrt(variance)
        miss, hit = ndtr(-points / sd), ndtr(points / sd)
    else:
        miss = (points < 0.0).astype(float)
        hit = 1.0 - miss
    rows = lams.size
    return np.stack([lams[:, np.newaxis] * miss, np.zeros((rows, grid.size)),
                     np.broadcast_to(miss, (rows, grid.size)),
                     np.broadcast_to(hit, (rows, grid.size))])


def smoothers(chain, grid):
    """
    Return the Gaussian transition of every step on a grid, its spectrum computed once.

    Entry ``k - 1`` smooths the functions of step k into the expectation of step
    ``k - 1`` (variance ``chain.variance[k - 1]``).  It depends on the chain and
    the grid's spacing and size alone, and is memoized for chains of up to
    :data:`MEMO_STEPS` steps.
    """
    def build():
        return tuple(Smoother(step_kernel(variance, grid.step, grid.resolution), grid.size)
                     for variance in chain.variance[:-1])
    if chain.steps > MEMO_STEPS:
        return build()
    key = array_key('smoothers', chain.variance, float(grid.step), int(grid.size),
                    float(grid.resolution))
    return _KERNELS.get(key, build)


def backward(chain, grid, lam, keep_policy=False):
    """
    Solve the Bellman recursion for one multiplier (or a family) and evaluate its policy.

    Parameters
    ----------
    chain : StatisticChain
        The normalized chain.
    grid : Grid
        The y-grid (normalized).
    lam : float or ndarray, shape (L,)
        Multiplier(s) of the miss indicator (>= 0); a family is solved in one sweep.
    keep_policy : bool
        Keep ``alpha_k`` and the probability tables of every step (one multiplier only).

    Returns
    -------
    Tables
        ``value, cost, miss, hit`` at step 0, shape (size,) (shape (N, size) for
        the probabilities when ``keep_policy``; shape (L, size) for a family),
        and ``alpha`` of shape (N, size).

    """
    family = np.ndim(lam) > 0
    lams = np.atleast_1d(np.asarray(lam, dtype=float))
    if keep_policy and (family or lams.size != 1):
        raise ValueError('keep_policy needs a single multiplier')
    rows = lams.size
    steps = chain.steps
    points = grid.points
    transitions = smoothers(chain, grid)
    alpha_table = np.zeros((steps, grid.size)) if keep_policy else None
    miss_table = np.zeros((steps, grid.size)) if keep_policy else None
    hit_table = np.zeros((steps, grid.size)) if keep_policy else None
    expected = _last_step(grid, chain.variance[-1], lams)
    for k in range(steps - 1, -1, -1):
        gain = chain.gain[k]
        if gain > 0.0:
            value, alpha = minimize(grid, expected[0], gain)
            moved = cubic_rows(grid, expected[1:], points + gain * alpha)
            tables = np.empty((4, rows, grid.size))
            tables[0] = value
            np.add(0.5 * gain * alpha * alpha, moved[0], out=tables[1])
            np.clip(moved[1:], 0.0, 1.0, out=tables[2:])
        else:
            alpha = np.zeros((rows, grid.size))
            tables = expected
        if keep_policy:
            alpha_table[k] = alpha[0]
            miss_table[k] = tables[2, 0]
            hit_table[k] = tables[3, 0]
        if k > 0:
            expected = transitions[k - 1](tables.reshape(4 * rows, grid.size)).reshape(
                4, rows, grid.size)
    if keep_policy:
        return Tables(value=tables[0, 0], cost=tables[1, 0], miss=miss_table, hit=hit_table,
                      alpha=alpha_table)
    if family:
        return Tables(value=tables[0], cost=tables[1], miss=tables[2], hit=tables[3],
                      alpha=None)
    return Tables(value=tables[0, 0], cost=tables[1, 0], miss=tables[2, 0], hit=tables[3, 0],
                  alpha=None)


def evaluate(chain, grid, rate, cost):
    """
    Evaluate a tabulated policy on the chain: expected energy, miss and hit probabilities.

    Parameters
    ----------
    chain : StatisticChain
        The normalized chain.
    grid : Grid
        The policy's grid.
    rate : callable
        ``rate(k)``: the normalized shift ``r_k`` at every node, shape (size,).
    cost : callable
        ``cost(k)``: the energy of step k at every node, shape (size,).

    Returns
    -------
    ndarray, shape (3, size)
        Rows: cost-to-go, miss, hit probability at step 0.

    """
    points = grid.points
    transitions = smoothers(chain, grid)
    expected = _last_step(grid, chain.variance[-1], np.zeros(1))[1:, 0]
    for k in range(chain.steps - 1, -1, -1):
        moved = cubic(grid, expected, points + rate(k))
        tables = np.stack([cost(k) + moved[0], np.clip(moved[1], 0.0, 1.0),
                           np.clip(moved[2], 0.0, 1.0)])
        if k > 0:
            expected = transitions[k - 1](tables)
    return tables


def at_start(grid, tables, start, spread):
    """Values of grid functions at the start ``z0``, averaged over ``N(z0, spread)``."""
    tables = np.atleast_2d(tables)
    if spread > 0.0:
        tables = smooth(tables, hat_kernel(spread, grid.step))
    return np.array([grid.interpolate(row, start) for row in tables])


@dataclass(frozen=True)
class DpSolution:
    """
    The sampled optimum for one target on one grid.

    Attributes
    ----------
    lam : float
        Multiplier.
    energy, miss, hit : float
        The policy's expected energy and probabilities (normalized frame).
    tables : Tables
        With the policy when it was kept.
    grid : Grid
    slope : float
        Secant slope of the residual in ``log lambda`` between the last two
        evaluations on this grid (nan after a single one).

    """

    lam: float
    energy: float
    miss: float
    hit: float
    tables: Tables
    grid: Grid
    slope: float = math.nan


def _sweep(chain, grid, log_lams, start, spread, residual, target_miss, bellman):
    lams = np.exp(log_lams)
    tables = backward(chain, grid, lams)
    rows = np.concatenate([tables.value if bellman else tables.cost, tables.miss, tables.hit])
    first, miss, hit = at_start(grid, rows, start, spread).reshape(3, lams.size)
    if bellman:
        return residual(miss, hit), first - lams * target_miss
    # The policy's Lagrangian: its energy where the constraint holds, stationary in lambda.
    return residual(miss, hit), first + lams * (miss - target_miss)


def search(chain, grid, start, spread, target_miss, target_hit, lam_guess, rough=None,
           local=True, bellman=False):
    """
    Find the multiplier on one grid by family sweeps (no policy kept).

    With ``local``, first local families around ``lam_guess``
    (:func:`.feedback_root.local_root`); when they do not bracket the root, and
    without ``local``, :func:`.feedback_root.family_root`, whose wide first sweep
    runs on the grid ``rough`` (coarser, same interval) when it is given.  The
    duals are the policy's Lagrangian ``E + lambda (q - q1)``, or with
    ``bellman`` the Bellman value's ``V - lambda q1``.

    Returns
    -------
    feedback_root.Search

    """
    residual = residual_function(target_miss, target_hit)

    def wide(log_lams):
        return _sweep(chain, rough or grid, log_lams, start, spread, residual, target_miss,
                      bellman)

    def narrow(log_lams):
        return _sweep(chain, grid, log_lams, start, spread, residual, target_miss, bellman)
    centre = math.log(max(lam_guess, 1e-12))
    return (local and local_root(narrow, centre)) or family_root(wide, narrow, centre)


def solve(chain, grid, start, spread, target_miss, target_hit, lam_guess, keep_policy=False,
          slope=None, tolerance=PROBABILITY_RTOL):
    """
    Find lambda so that the optimal policy's probability is the target, on one grid.

    The root is taken on the logarithm of the smaller of the target's miss and
    hit probabilities (tail targets keep their relative accuracy) as a function
    of ``log lambda``: Newton steps from ``lam_guess`` with the derivative
    ``slope`` (from :func:`search` on a coarser grid) and then the secant, or,
    without a slope or when that fails, the secant method from ``lam_guess`` (a
    bracketing search when that fails too).  ``tolerance`` bounds the residual
    (:data:`PROBABILITY_RTOL` by default).

    Returns
    -------
    DpSolution

    """
    residual_of = residual_function(target_miss, target_hit)
    last = {}
    history = []

    def residual(log_lam):
        lam = math.exp(log_lam)
        tables = backward(chain, grid, lam, keep_policy=keep_policy)
        rows = [tables.cost, tables.miss[0] if keep_policy else tables.miss,
                tables.hit[0] if keep_policy else tables.hit]
        energy, miss, hit = at_start(grid, np.stack(rows), start, spread)
        last.update(lam=lam, tables=tables, energy=float(energy), miss=float(miss),
                    hit=float(hit))
        history.append((log_lam, float(residual_of(miss, hit))))
        return history[-1][1]

    def solution():
        slope = math.nan
        if len(history) > 1:
            (x0, r0), (x1, r1) = history[-2:]
            if x1 != x0 and math.isfinite(r1 - r0):
                slope = (r1 - r0) / (x1 - x0)
        return DpSolution(lam=last['lam'], energy=last['energy'], miss=last['miss'],
                          hit=last['hit'], tables=last['tables'], grid=grid, slope=slope)

    x1 = math.log(max(lam_guess, 1e-12))
    if slope is not None and math.isfinite(slope) and slope < 0.0:
        r1 = residual(x1)
        if abs(r1) <= tolerance:
            return solution()
        x0, r0 = x1, r1
        x1 = x0 - r0 / slope
        r1 = residual(x1)
        for _ in range(NEWTON_STEPS):
            if abs(r1) <= tolerance:
                return solution()
            if not (math.isfinite(r0) and math.isfinite(r1)) or r1 == r0:
                break
            x0, x1 = x1, x1 - r1 * (x1 - x0) / (r1 - r0)
            r0, r1 = r1, residual(x1)
        x1 = math.log(max(lam_guess, 1e-12))
    x0 = x1
    x1 = x0 + SECANT_STEP
    r0, r1 = residual(x0), residual(x1)
    converged = False
    for _ in range(40):
        if not (math.isfinite(r0) and math.isfinite(r1)) or r1 == r0:
            break
        x0, x1 = x1, x1 - r1 * (x1 - x0) / (r1 - r0)
        r0, r1 = r1, residual(x1)
        if abs(r1) <= tolerance:
            converged = True
            break
    if not converged:
        low, high = x1 - 1.0, x1 + 1.0
        while residual(low) < 0.0:
            low -= 2.0
        while residual(high) > 0.0:
            high += 2.0
        x1 = scipy.optimize.brentq(residual, low, high, xtol=1e-14, maxiter=200)
        residual(x1)
    return solution()
