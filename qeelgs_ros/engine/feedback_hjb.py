"""
The continuous-time closed-loop optimum: the HJB of the predicted statistic by Cole-Hopf steps.

In the time ``u = s^2(t) / s0^2`` (the normalized noise variance still to come,
``u = 0`` at T) and ``z = (y - a) / s0`` the value of the Lagrangian problem obeys

    V_u = 1/2 V_zz - theta(u) V_z^2 / 2,    theta = 1 / kappa = b / sigma^2,
    V(0, z) = lambda 1{z < 0},               alpha = -V_y.

For constant theta the Cole-Hopf transform ``phi = exp(-theta V)`` turns it
into the heat equation ``phi_u = phi_zz / 2``, solved exactly by Gaussian
smoothing.  The solver freezes theta on each slice of a time grid graded
toward T (``tau_k = T (k/N)^2``) at its slice average ``Delta beta / Delta u``
(so a constant-kappa plant is solved exactly, whatever the grid), smooths
spectrally, and carries the miss and hit probabilities of the policy
(``dV/dlambda``) along.  The frozen-theta error is ``O(N^-2)``; three levels
``N, 2N, 4N`` give a Richardson value and an error estimate.  The multiplier is
found on the coarsest level; the finer levels evaluate the dual function
``V(lambda) - lambda q1`` there, whose maximum over lambda is flat (the
resulting error is ``O(N^-4)``).
"""

from dataclasses import dataclass
import math

import numpy as np
import scipy.optimize
from scipy.special import erfcx, ndtr

from .feedback_grid import Grid, spectral_smooth
from .feedback_memo import array_key, Memo
from .feedback_root import family_root, residual_function
from .gramians import gramians

#: Time-grid exponent: ``tau_k = T (k / N)^GRADING`` (time to go).
GRADING = 2.0
#: Slices of the three Richardson levels.
LEVELS = (32, 64, 128)
#: Coarsest and finest grid spacing of the HJB [normalized units].
HJB_STEP = 0.01
MIN_HJB_STEP = 0.004
#: The first slice is at least this many grid steps wide (in standard deviations).
RESOLUTION = 2.0
_PROFILES = Memo()


@dataclass(frozen=True)
class Profile:
    """
    The slices ``[t_{k+1}, t_k]`` of ``[0, T]``, counted from T backwards.

    Attributes
    ----------
    noise : ndarray, shape (K,)
        ``int sigma^2 dt / s0^2`` over each slice (sums to 1).
    gain : ndarray, shape (K,)
        ``int b dt / s0^2`` over each slice.
    terminal_variance : float
        ``s0^2 = w^T V_T w`` (noise only).

    """

    noise: np.ndarray
    gain: np.ndarray
    terminal_variance: float

    def coarsened(self, factor):
        """Return the profile with every ``factor`` consecutive slices merged."""
        return Profile(noise=self.noise.reshape(-1, factor).sum(axis=1),
                       gain=self.gain.reshape(-1, factor).sum(axis=1),
                       terminal_variance=self.terminal_variance)


def profile(A, Sigma, gram_weight, w, horizon, steps=LEVELS[-1], grading=GRADING):
    """
    Return the :class:`Profile` of ``y_t = w^T e^{A (T - t)} x_t`` on a graded grid.

    Each slice's integrals ``c^T G c`` use the Gramians of the slice alone and the
    costate ``c = e^{A^T tau} w`` at its end nearer T, so that no difference of
    large numbers is formed.  It depends on the plant alone and is memoized.
    """
    arrays = [np.asarray(array, dtype=float) for array in (A, Sigma, gram_weight, w)]
    return _PROFILES.get(array_key('profile', *arrays, float(horizon), int(steps),
                                   float(grading)),
                         lambda: _profile(*arrays, horizon, steps, grading))


def _profile(A, Sigma, gram_weight, w, horizon, steps, grading):
    times = horizon * (np.arange(steps + 1) / steps) ** grading
    costate = np.asarray(w, dtype=float)
    noise = np.empty(steps)
    gain = np.empty(steps)
    for k in range(steps):
        transition, (noise_gram, gain_gram) = gramians(A, [Sigma, gram_weight],
                                                       times[k + 1] - times[k])
        noise[k] = costate @ noise_gram @ costate
        gain[k] = costate @ gain_gram @ costate
        costate = transition.T @ costate
    total = float(noise.sum())
    noise, gain = noise / total, np.maximum(gain, 0.0) / total
    noise.flags.writeable = gain.flags.writeable = False
    return Profile(noise=noise, gain=gain, terminal_variance=total)


def _first_slices(noise, step):
    """Return how many leading slices are merged so that the first is resolved by the grid."""
    needed = (RESOLUTION * step) ** 2
    return int(np.searchsorted(np.cumsum(noise), needed)) + 1


def cole_hopf(prof, grid, lams, start, spread, value_only=False):
    """
    Solve the HJB for several multipliers at once; values at the start.

    Parameters
    ----------
    prof : Profile
        The slices.
    grid : Grid
        From :func:`hjb_grid`.
    lams : ndarray, shape (L,)
        Multipliers (``theta lambda`` must stay below about 700).
    start : float
        Normalized start ``z_0``.
    spread : float
        Normalized variance of ``z_0`` (the constraint is then on the average).
    value_only : bool
        Carry the value alone (the rows are smoothed independently, so it is the
        same to the bit); miss and hit are then None.

    Returns
    -------
    value, miss, hit : ndarray, shape (L,)

    """
    lams = np.atleast_1d(np.asarray(lams, dtype=float))[:, np.newaxis]
    points = grid.points
    first = _first_slices(prof.noise, grid.step)
    noise = np.concatenate([[prof.noise[:first].sum()], prof.noise[first:]])
    gain = np.concatenate([[prof.gain[:first].sum()], prof.gain[first:]])
    rows = lams.shape[0]
    sd = math.sqrt(noise[0])
    theta = gain[0] / noise[0]
    below, above = ndtr(-points / sd), ndtr(points / sd)
    if theta > 0.0:
        tilt = np.expm1(-theta * lams)
        kept = np.exp(-theta * lams)
        # phi = above + kept * below, two positive terms; log1p where phi is near 1.
        phi = np.maximum(above + kept * below, np.finfo(float).tiny)
        change = tilt * below
        with np.errstate(divide='ignore', invalid='ignore'):
            value = np.where(change > -0.5, -np.log1p(np.maximum(change, -0.5)),
                             -np.log(phi)) / theta
        miss = kept * below / phi
        hit = above / phi
    else:
        value = lams * below
        miss = np.broadcast_to(below, (rows, grid.size)).copy()
        hit = np.broadcast_to(above, (rows, grid.size)).copy()
    if value_only:
        return _value_only(noise, gain, grid, lams, value, start, spread)
    for k in range(1, noise.size):
        theta = gain[k] / noise[k]
        if theta > 0.0:
            shifted = np.expm1(-theta * value)
            smoothed = spectral_smooth(
                np.concatenate([shifted, (1.0 + shifted) * miss, (1.0 + shifted) * hit]),
                grid, noise[k])
            phi = np.maximum(1.0 + smoothed[:rows], np.finfo(float).tiny)
            value = -np.log(phi) / theta
            miss = smoothed[rows:2 * rows] / phi
            hit = smoothed[2 * rows:] / phi
        else:
            smoothed = spectral_smooth(np.concatenate([value, miss, hit]), grid, noise[k])
            value, miss, hit = smoothed[:rows], smoothed[rows:2 * rows], smoothed[2 * rows:]
        value = np.clip(value, 0.0, lams)
        miss = np.clip(miss, 0.0, 1.0)
        hit = np.clip(hit, 0.0, 1.0)
    tables = np.concatenate([value, miss, hit])
    if spread > 0.0:
        tables = spectral_smooth(tables, grid, spread)
    at = np.array([np.interp(start, grid.points, row) for row in tables])
    return at[:rows], at[rows:2 * rows], at[2 * rows:]


def _value_only(noise, gain, grid, lams, value, start, spread):
    """Run the slices of :func:`cole_hopf` after the first for the value alone."""
    for k in range(1, noise.size):
        theta = gain[k] / noise[k]
        if theta > 0.0:
            smoothed = spectral_smooth(np.expm1(-theta * value), grid, noise[k])
            value = -np.log(np.maximum(1.0 + smoothed, np.finfo(float).tiny)) / theta
        else:
            value = spectral_smooth(value, grid, noise[k])
        value = np.clip(value, 0.0, lams)
    if spread > 0.0:
        value = spectral_smooth(value, grid, spread)
    return np.array([np.interp(start, grid.points, row) for row in value]), None, None


def hjb_grid(prof, start, spread):
    """Return the HJB's grid: its spacing resolves the first slice; it covers start and 0."""
    step = min(HJB_STEP, max(MIN_HJB_STEP, math.sqrt(prof.noise[0]) / RESOLUTION))
    margin = 9.0 + 6.0 * math.sqrt(spread)
    return Grid.covering(min(start, 0.0), max(start, 0.0), step=step, margin=margin,
                         anchor=start)


@dataclass(frozen=True)
class HjbSolution:
    """
    The continuous optimum from three Richardson levels.

    Attributes
    ----------
    energy : float
        Richardson value of the feedback energy (normalized units are physical: energy).
    error : float
        Estimate of its absolute error (difference of two Richardson values).
    lam : float
        Multiplier (root on the coarsest level).
    levels : tuple of float
        Energies of the levels ``N, 2N, 4N``.

    """

    energy: float
    error: float
    lam: float
    levels: tuple


def root(function, guess):
    """Return a root of a decreasing ``function`` on ``lambda >= 0`` (``function(0) > 0``)."""
    low, high = 0.0, max(guess, 1e-6)
    for _ in range(80):
        if function(high) < 0.0:
            break
        low, high = high, 2.0 * high
    return scipy.optimize.brentq(function, low, high, xtol=1e-15, rtol=1e-13, maxiter=200)


def _residual(evaluate, target_miss, target_hit):
    use_miss = target_miss <= target_hit
    goal = math.log(target_miss if use_miss else target_hit)

    def residual(lam):
        _, miss, hit = evaluate(lam)
        probability = float(miss[0] if use_miss else hit[0])
        if not probability > 0.0:
            return -math.inf if use_miss else math.inf
        return math.log(probability) - goal if use_miss else goal - math.log(probability)
    return residual


def coarse_root(prof, grid, start, spread, target_miss, target_hit, lam_guess):
    """
    Return the multiplier of the level ``prof`` on ``grid`` (relative accuracy about 1e-9).

    Two family sweeps (:func:`.feedback_root.family_root`): the wide one on the
    grid of twice the spacing, the narrow one on ``grid``.  When no family
    brackets the root, the bracketing search of :func:`root`.
    """
    residual = residual_function(target_miss, target_hit)
    rough = Grid(start=grid.start, step=2.0 * grid.step, size=(grid.size + 1) // 2)

    def sweep(on):
        def run(log_lams):
            lams = np.exp(log_lams)
            value, miss, hit = cole_hopf(prof, on, lams, start, spread)
            return residual(miss, hit), value - lams * target_miss
        return run

    try:
        return family_root(sweep(rough), sweep(grid), math.log(max(lam_guess, 1e-12))).lam
    except ArithmeticError:
        def single(lam):
            return cole_hopf(prof, grid, [lam], start, spread)
        return root(_residual(single, target_miss, target_hit), lam_guess)


def continuous_optimum(prof, start, spread, target_miss, target_hit, lam_guess):
    """
    Return the continuous closed-loop minimum energy with its error estimate.

    Parameters
    ----------
    prof : Profile
        On the finest level (``LEVELS[-1]`` slices).
    start, spread : float
        Normalized start and its variance.
    target_miss, target_hit : float
        Target probabilities (normalized frame: the event is ``z_T >= 0``).
    lam_guess : float
        Starting multiplier for the bracket.

    Returns
    -------
    HjbSolution

    """
    profiles = [prof.coarsened(LEVELS[-1] // level) for level in LEVELS]
    grid = hjb_grid(prof, start, spread)
    lam = coarse_root(profiles[0], grid, start, spread, target_miss, target_hit, lam_guess)
    energies = []
    for level in profiles:
        value, _, _ = cole_hopf(level, grid, [lam], start, spread, value_only=True)
        energies.append(float(value[0]) - lam * target_miss)
    first = energies[1] + (energies[1] - energies[0]) / 3.0
    second = energies[2] + (energies[2] - energies[1]) / 3.0
    error = max(abs(second - first), 4.0 * np.finfo(float).eps * abs(second))
    return HjbSolution(energy=second, error=error, lam=lam, levels=tuple(energies))


def h_transform_multiplier(kappa, target, base, remaining, z):
    """
    Return the constant-kappa optimal multiplier ``alpha = kappa d/dz log h`` (normalized).

    ``h(z) = (p1/p0) Phi(z/s) + (q1/q0) Phi(-z/s)`` with ``s^2 = remaining``;
    written with Mills ratios so that tails neither under- nor overflow.

    Parameters
    ----------
    kappa : float
        The constant ``sigma^2 / b``.
    target, base : Probability
        In the normalized frame (event ``z_T >= 0``).
    remaining : float or ndarray
        Normalized noise variance still to come, > 0.
    z : float or ndarray
        Normalized statistic.

    Returns
    -------
    ndarray
        ``alpha`` per unit ``1 / s0`` (physical ``alpha = alpha_normalized / s0``).

    """
    s = np.sqrt(remaining)
    x = np.asarray(z, dtype=float) / s
    mills_up = math.sqrt(math.pi / 2.0) * erfcx(-x / math.sqrt(2.0))
    mills_down = math.sqrt(math.pi / 2.0) * erfcx(x / math.sqrt(2.0))
    ratio_hit, ratio_miss = target.p / base.p, target.q / base.q
    slope = difference(base, target) / (base.p * base.q)
    return kappa * slope / (s * (ratio_hit * mills_up + ratio_miss * mills_down))


def difference(start, end):
    """``end.p - start.p`` from the representations that carry it exactly."""
    if start.exact == 'q' and end.exact == 'q':
        return start.q - end.q
    if start.exact != 'q' and end.exact != 'q':
        return end.p - start.p
    if min(start.p, end.p) < 0.5:
        return end.p - start.p
    return start.q - end.q
