"""
Check 5: events beyond halfspaces need at least the Borell-Sudakov-Tsirelson energy (Lemma 1).

Interval events ``{a1 <= w^T X_T <= a2}`` and a ball in whitened terminal
coordinates, each with baseline p0: the least energy reaching p1 is found
(root finding, a convex problem by its KKT condition), compared with the
lower bound, and the inputs that realize it are simulated.
"""

from dataclasses import dataclass
import math

import numpy as np
import scipy.linalg
from scipy.special import ndtr, ndtri

from .outcome import aggregate, Case, Check, ENERGY_RTOL, statistical
from .progress import Tracker
from .request import check_paths, DEFAULT_PATHS, seed_sequence
from .simulations import costates, simulate_inputs
from .. import simulation

__all__ = ['ball_energy', 'BallEvent', 'check_events', 'cost', 'INTERVAL_LENGTHS',
           'interval_energies', 'IntervalEvent', 'NUMBER', 'run', 'SEED_KEY', 'TITLE']

NUMBER = 5
TITLE = 'interval and ball events (Lemma 1)'
#: Spawn key of this check; below it the interval index, and BALL_KEY for the ball.
SEED_KEY = 5
BALL_KEY = 9
#: Interval lengths, as multiples of the shortest feasible one.
INTERVAL_LENGTHS = (1.1, 1.5, 3.0)


def cost(setup, chosen, fine_steps):
    """Path-steps per path this check simulates."""
    return (len(INTERVAL_LENGTHS) + 1) * setup.steps


@dataclass(frozen=True)
class IntervalEvent:
    """
    An interval event ``{lower <= w^T X_T <= upper}`` (or its complement) and its energy.

    Attributes
    ----------
    length : float
        Length in standard deviations of ``w^T X_T``.
    lower, upper : float
        Ends, in units of ``w^T X_T``.
    shift : float
        Standardized mean shift d that reaches p1.
    energy : float
        ``d^2 / (2 R_T^2)``.
    margin : float
        ``energy - E_min`` (Lemma 1: never negative).
    complement : bool
        The event is the outside of the interval (p1 < p0).

    """

    length: float
    lower: float
    upper: float
    shift: float
    energy: float
    margin: float
    complement: bool


@dataclass(frozen=True)
class BallEvent:
    """
    A ball ``{|F^-1 (X_T - center)| <= radius}`` (or its complement) and its least energy.

    Attributes
    ----------
    center : ndarray, shape (n,)
        In state units.
    factor : ndarray, shape (n, n)
        Lower Cholesky factor F of the terminal covariance.
    radius : float
        In whitened units.
    shift : ndarray, shape (n,)
        Terminal mean shift mu of the least-energy input [state units].
    energy : float
        ``|nu|^2 / 2`` of that input.
    bound : float
        ``gap^2 / (2 max_w R^2)``, the Borell-Sudakov-Tsirelson bound.
    r2_max : float
        ``max_w R_T^2(w)``.
    complement : bool
        The event is the outside of the ball (p1 < p0).

    """

    center: np.ndarray
    factor: np.ndarray
    radius: float
    shift: np.ndarray
    energy: float
    bound: float
    r2_max: float
    complement: bool


def _increasing_pair(setup):
    """``(p0', p1', s)``: event C with ``P(C)`` rising from p0' to p1' as the mean moves by s."""
    gap = setup.energy.z_gap
    if gap >= 0:
        return setup.baseline.p, setup.target.p, 1.0
    return setup.baseline.q, setup.target.q, -1.0


def interval_energies(setup, lengths=INTERVAL_LENGTHS):
    """
    Intervals ``{a1 <= w^T X_T <= a2}`` with baseline p0 and the energy to reach p1.

    In standard units ``x = (w^T X_T - m0) / sqrt(v)`` the interval C = [l, l + L]
    (mirrored when p1 < p0, and the event is then its complement) has
    ``Phi(l + L) - Phi(l) = p0'``; the standardized mean shift d with
    ``Phi(l + L - d) - Phi(l - d) = p1'`` is found by root finding, and the
    least energy of that shift is ``d^2 / (2 R_T^2)``.

    Returns
    -------
    list of IntervalEvent

    """
    from scipy.optimize import brentq  # loaded on use: importing validation stays cheap
    low_p, high_p, sign = _increasing_pair(setup)
    shortest = 2.0 * float(ndtri(0.5 * (1.0 + high_p)))
    r2 = setup.energy.r2
    intervals = []
    for factor in lengths:
        length = factor * shortest

        def mass(start, d=0.0, length=length):
            return float(ndtr(start + length - d) - ndtr(start - d))
        start = brentq(lambda s: mass(s) - low_p, -0.5 * length, 40.0 + length, xtol=1e-14)
        d = brentq(lambda d: mass(start, d) - high_p, 0.0, start + 0.5 * length, xtol=1e-14) \
            if high_p > low_p else 0.0
        lo, hi = (start, start + length) if sign > 0 else (-start - length, -start)
        energy = 0.5 * d * d / r2 if r2 > 0 else math.inf
        intervals.append(IntervalEvent(
            length=length, lower=setup.mean0 + setup.sd * lo, upper=setup.mean0 + setup.sd * hi,
            shift=d, energy=energy, margin=energy - setup.energy.e_min, complement=sign < 0))
    return intervals


def _square_root(matrix):
    values, vectors = np.linalg.eigh(0.5 * (matrix + matrix.T))
    return (vectors * np.sqrt(np.clip(values, 0.0, None))) @ vectors.T


def ball_energy(setup):
    """
    Find a ball in whitened terminal coordinates with baseline p0, and its least energy.

    With ``F F^T = V`` (terminal covariance, Cholesky) and ``y = F^-1 (X_T - m_T)``,
    the event is ``{|y - c| <= r}`` with ``c = D e`` along the whitened normal
    ``e = F^T w / |F^T w|``; ``P = ncx2.cdf(r^2, n, |mean - c|^2)``.  A terminal
    mean shift ``mu = S nu`` (``S = W_c^{1/2}``) costs ``|nu|^2 / 2``; the least
    ``|nu|`` reaching the distance rho with ``ncx2.cdf(r^2, n, rho^2) = p1'``
    solves the convex problem by its KKT condition
    ``nu = -eta (I + eta G^T G)^-1 G^T b``, ``G = F^-1 S``, ``b = -c``.

    Returns
    -------
    BallEvent or None
        None when no such ball is reachable.

    """
    from scipy.optimize import brentq  # loaded on use: importing validation stays cheap
    # Imported here: scipy.stats is slow to import and only this check needs it.
    from scipy.stats import chi2, ncx2
    model = setup.model
    grams = setup.solver.cache.horizon(model.horizon)
    variance = grams.V.copy()
    if model.P0 is not None:
        variance += grams.transition @ model.P0 @ grams.transition.T
    factor = np.linalg.cholesky(0.5 * (variance + variance.T))
    root = _square_root(grams.W)
    gain = scipy.linalg.solve_triangular(factor, root, lower=True)
    left, singular, right_t = np.linalg.svd(gain)
    low_p, high_p, sign = _increasing_pair(setup)
    n = model.state_dim
    normal = factor.T @ model.w
    normal = sign * normal / np.linalg.norm(normal)
    rank = int(np.count_nonzero(singular > 1e-12 * singular[0])) if singular[0] > 0 else 0
    gap = setup.energy.z_gap
    r2_max = float(singular[0] ** 2)
    bound = 0.5 * gap * gap / r2_max
    for distance in (1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0):
        center = distance * normal
        radius2 = float(ncx2.ppf(low_p, n, distance * distance))
        offset = -center
        along = left[:, :rank].T @ offset
        floor2 = max(float(offset @ offset - along @ along), 0.0)
        best = float(ncx2.cdf(radius2, n, floor2)) if floor2 > 0 else float(chi2.cdf(radius2, n))
        if best > high_p + 0.5 * (1.0 - high_p):
            break
    else:
        return None
    if high_p > low_p:
        target2 = brentq(lambda lam: float(ncx2.cdf(radius2, n, lam)) - high_p,
                         max(floor2, 1e-12), distance * distance, xtol=1e-13, rtol=1e-13)
    else:
        target2 = distance * distance
    s2 = singular[:rank] ** 2

    def residual2(eta):
        return floor2 + float(np.sum((along / (1.0 + eta * s2)) ** 2))
    upper = 1.0
    while residual2(upper) > target2:
        upper *= 4.0
    eta = brentq(lambda e: residual2(e) - target2, 0.0, upper, xtol=1e-15, rtol=1e-14) \
        if residual2(0.0) > target2 else 0.0
    nu = -right_t[:rank].T @ (eta * singular[:rank] * along / (1.0 + eta * s2))
    shift = root @ nu
    return BallEvent(center=grams.transition @ model.x0 + factor @ center, factor=factor,
                     radius=math.sqrt(radius2), shift=shift, energy=0.5 * float(nu @ nu),
                     bound=bound, r2_max=r2_max, complement=sign < 0)


def _inputs_for_shift(setup, shift):
    """
    ZOH inputs moving the terminal mean by the vector ``shift`` (least zoh-metric energy).

    ``U_k = M^+ B_d^T g_k / dt`` with ``g_k = (A_d^T)^{N-1-k} lambda`` and
    ``lambda = W_zoh^+ shift``.
    """
    sampled = setup.solver.cache.sampled(setup.model.horizon, setup.sample_time)
    costate = np.linalg.lstsq(sampled.W_zoh, shift, rcond=1e-12)[0]
    return costates(sampled.chain.A_d, costate, sampled.steps) @ sampled.gain_zoh.T


def check_events(setup, paths=DEFAULT_PATHS, seed=0, progress=None, should_stop=None):
    """
    Check 5: interval and ball events need at least the halfspace-type energy (Lemma 1).

    Interval events depend on ``w^T X_T`` alone, so their energy is compared with
    the halfspace ``E_min`` of the same w.  For the ball the valid lower bound is
    ``gap^2 / (2 max_w R_T^2(w))`` (the best halfspace): the paper's formula
    with the event's own w is not a bound for a general set.  The inputs that
    realize the found energies are simulated and must reach p1.

    Returns
    -------
    list of Check
        'interval_energy', 'interval_probability', 'ball_energy', 'ball_probability'.

    """
    paths = check_paths(paths)
    model = setup.model
    tracker = Tracker(progress, (len(INTERVAL_LENGTHS) + 1) * paths * setup.steps)
    intervals = interval_energies(setup)
    e_min = setup.energy.e_min
    margin = min(item.margin for item in intervals)
    text = ', '.join(f'L = {item.length:.3g} sd: dE = {item.margin:.3e}'
                     for item in intervals)
    checks = [Check('interval_energy', bool(margin >= -ENERGY_RTOL * e_min), margin, 0.0,
                    detail=f'energy of interval events minus E_min (3 lengths): {text}; found '
                    'by root finding, deterministic', number=NUMBER, relation='>=')]
    plan = setup.solver.plan(**setup.probabilities)
    cases = []
    for index, item in enumerate(intervals):
        gap = abs(setup.energy.z_gap)
        inputs = plan.u * (item.shift / gap) if gap > 0 else plan.u
        statistic = simulation.interval(model.w, item.lower, item.upper,
                                        complement=item.complement)
        result = simulate_inputs(setup, inputs, paths, seed_sequence(seed, SEED_KEY, index),
                                 tracker, should_stop, statistics={'event': statistic})
        cases.append(Case(result['event'], setup.target, f'L = {item.length:.3g} sd'))
    checks.append(aggregate('interval_probability', NUMBER, cases,
                            f'P(interval event) under the input found for it, {paths} paths'))

    ball = ball_energy(setup)
    if ball is None:
        checks.append(Check('ball_energy', True, math.nan, math.nan, number=NUMBER, relation='>=',
                            detail='not applicable: no ball with this p0 reaches p1'))
        return checks
    ball_margin = ball.energy - ball.bound
    checks.append(Check(
        'ball_energy', bool(ball_margin >= -ENERGY_RTOL * max(ball.bound, 1e-300)),
        ball_margin, 0.0, number=NUMBER, relation='>=',
        detail=(f'ball (whitened radius {ball.radius:.4g}) needs E = {ball.energy:.8g}; '
                f'bound gap^2 / (2 max_w R^2) = {ball.bound:.8g} with max_w R^2 = '
                f'{ball.r2_max:.6g}; the halfspace value for this w, E_min = {e_min:.8g}, '
                f'is {"also" if ball.energy >= e_min else "not"} below it')))
    inputs = _inputs_for_shift(setup, ball.shift)
    statistic = simulation.ellipsoid(ball.center, ball.factor, ball.radius,
                                     complement=ball.complement)
    result = simulate_inputs(setup, inputs, paths, seed_sequence(seed, SEED_KEY, BALL_KEY),
                             tracker, should_stop, statistics={'event': statistic})
    checks.append(statistical('ball_probability', NUMBER, result['event'], setup.target,
                              f'P(ball event) under the input found for it, {paths} paths'))
    return checks


def run(setup, paths, seed, progress=None, should_stop=None, cache=None):
    """Run this check as part of a validation (:func:`.run.run_validation`)."""
    return check_events(setup, paths, seed, progress=progress, should_stop=should_stop)
