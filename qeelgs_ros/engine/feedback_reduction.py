"""
The reduction of the closed loop to the predicted terminal statistic.

``y_t = w^T Psi(T, t) x_t`` obeys ``dy = b alpha dt + sigma dB`` with
``b = w^T Psi B M^+ B^T Psi^T w``, ``sigma^2 = w^T Psi Sigma Psi^T w`` and
``kappa = sigma^2 / b``.  This module gives the frame of y (mean, spread and
targets, mirrored below the baseline), the kappa profile and its range, the
binary divergence ``kl(p1 || p0)``, and the sampled chain of y on a ZOH grid;
:mod:`.feedback` solves the optimum on them.
"""

from dataclasses import dataclass
import math

import numpy as np
import scipy.linalg

from . import feedback_hjb
from .control import adjoint_sequence
from .equality import Probability
from .feedback_dp import StatisticChain
from .feedback_memo import array_key, Memo
from .model import ModelError
from .terminal import ACCURACY_RTOL

__all__ = ['binary_kl', 'CONSTANT_RTOL', 'Frame', 'GAIN_RTOL', 'is_reachable', 'KAPPA_POINTS',
           'kappa_profile', 'KappaRange', 'kappa_range', 'MODES', 'sampled_chain',
           'terminal_frame']

#: Sampled metrics, as for plans.
MODES = ('zoh', 'discrete')
#: Points of the uniform time grid on which kappa is scanned (then refined).
KAPPA_POINTS = 257
#: kappa counts as constant when ``kappa_max / kappa_min - 1`` is below this.
CONSTANT_RTOL = 1e-9
#: ``b(t)`` below this fraction of its largest value counts as zero (kappa infinite; with
#: ``sigma^2(t)`` zero too, kappa is left out).
GAIN_RTOL = 1e-13
_TERMS = 24
#: What depends on the plant alone (kappa range, chains of the statistic).
_PLANT_MEMO = Memo()


def _g(x):
    """``(1 + x) log(1 + x) - x`` without cancellation (>= 0)."""
    if abs(x) < 0.1:
        return math.fsum((-1.0) ** k * x ** k / (k * (k - 1)) for k in range(2, _TERMS))
    if x <= -1.0:
        return 1.0
    return (1.0 + x) * math.log1p(x) - x


def binary_kl(target, base):
    """
    Binary divergence ``kl(p1 || p0) = p1 log(p1/p0) + q1 log(q1/q0)`` without cancellation.

    Written as ``p0 g(d/p0) + q0 g(-d/q0)``, ``g(x) = (1 + x) log(1 + x) - x``,
    ``d = p1 - p0`` taken from the exactly given representations: both terms are
    nonnegative, so tails (``q1 = 1e-12``) and tiny gaps keep their digits.

    Parameters
    ----------
    target, base : Probability
        p1 and p0.

    Returns
    -------
    float

    """
    delta = feedback_hjb.difference(base, target)
    if delta == 0.0:
        return 0.0
    return base.p * _g(delta / base.p) + base.q * _g(-delta / base.q)


def _mirrored(probability):
    swap = {'p': 'q', 'q': 'p', 'z': 'z'}
    return Probability(probability.q, probability.p, -probability.z, swap[probability.exact])


@dataclass(frozen=True)
class Frame:
    """
    The normalized frame ``z = sign (y - offset) / scale`` in which the target lies above.

    Attributes
    ----------
    sign : float
        +1, or -1 when ``p1 < p0`` (then the event is mirrored).
    target, base : Probability
        Target and baseline of the normalized event ``{z_T >= 0}``.
    start : float
        Normalized start (the mean of ``z_0`` for a random initial state).
    spread : float
        Normalized variance of ``z_0`` (0 for a deterministic x0).
    scale : float
        ``s0 = sqrt(w^T V_T w)`` (noise only) [units of y].
    offset : float
        Threshold in y at which the baseline is p0 (the model's threshold
        when p0 is the model's own).

    """

    sign: float
    target: Probability
    base: Probability
    start: float
    spread: float
    scale: float
    offset: float

    @classmethod
    def create(cls, target, base, mean, scale, spread):
        """Build the frame from the physical mean of ``y_0``, ``s0`` and the normalized spread."""
        sign = 1.0 if target.p >= base.p else -1.0
        if sign < 0:
            target, base = _mirrored(target), _mirrored(base)
        start = base.z * math.sqrt(1.0 + spread)
        return cls(sign=sign, target=target, base=base, start=start, spread=spread,
                   scale=scale, offset=mean - sign * scale * start)


@dataclass(frozen=True)
class KappaRange:
    """``kappa_min``, ``kappa_max`` of ``kappa(t) = sigma^2 / b`` on ``[0, T]`` (inf: b = 0)."""

    kappa_min: float
    kappa_max: float

    @property
    def constant(self):
        """Whether kappa is constant to :data:`CONSTANT_RTOL`."""
        return math.isfinite(self.kappa_max) and (
            self.kappa_max - self.kappa_min <= CONSTANT_RTOL * self.kappa_min)


def kappa_profile(A, Sigma, gram_weight, w, horizon, times):
    """
    Return ``b(t)``, ``sigma^2(t)`` and ``kappa(t)`` of the predicted statistic.

    Parameters
    ----------
    A, Sigma : ndarray, shape (n, n)
        Drift and diffusion of the plant.
    gram_weight : ndarray, shape (n, n)
        ``B M^+ B^T`` (or ``B R^-1 B^T``).
    w : ndarray, shape (n,)
        Event normal.
    horizon : float
        T [s].
    times : array_like, shape (K,)
        Times t in ``[0, T]`` [s].

    Returns
    -------
    gain, noise, kappa : ndarray, shape (K,)

    """
    times = np.asarray(times, dtype=float)
    costates = np.stack([scipy.linalg.expm(A.T * (horizon - t)) @ w for t in times])
    return _forms(costates, Sigma, gram_weight)


def _forms(costates, Sigma, gram_weight):
    gain = np.einsum('ki,ij,kj->k', costates, gram_weight, costates)
    noise = np.einsum('ki,ij,kj->k', costates, Sigma, costates)
    tiny = np.finfo(float).tiny
    zero = gain <= GAIN_RTOL * max(float(gain.max()), tiny)
    # With a singular Sigma the costate can leave range(Sigma) and range(B M^+ B^T) at once
    # (w at t = T for noise on velocities only): y neither moves nor diffuses there, and
    # kappa = 0 / 0 is no constraint (NaN, left out of the range).
    idle = zero & (noise <= GAIN_RTOL * max(float(noise.max()), tiny))
    with np.errstate(divide='ignore'):
        kappa = np.where(zero, math.inf, noise / np.where(zero, 1.0, gain))
    kappa = np.where(idle, math.nan, kappa)
    return np.maximum(gain, 0.0), noise, kappa


def kappa_range(A, Sigma, gram_weight, w, horizon, points=KAPPA_POINTS):
    """
    Return the :class:`KappaRange` of kappa on ``[0, T]``.

    Scanned on a uniform grid (one exponential, then the adjoint recursion);
    each extremum is refined by a bounded scalar search between its neighbours.
    It depends on the plant alone and is memoized (:mod:`.feedback_memo`).
    """
    arrays = [np.asarray(array, dtype=float) for array in (A, Sigma, gram_weight, w)]
    return _PLANT_MEMO.get(array_key('kappa', *arrays, float(horizon), int(points)),
                           lambda: _kappa_range(*arrays, horizon, points))


def _kappa_range(A, Sigma, gram_weight, w, horizon, points):
    import scipy.optimize
    times = np.linspace(0.0, horizon, points)
    step = scipy.linalg.expm(A * (horizon / (points - 1)))
    costates = adjoint_sequence(step, w, points)
    gain, noise, kappa = _forms(costates, Sigma, gram_weight)
    active = ~np.isnan(kappa)  # the idle points of a singular Sigma say nothing
    if not np.isfinite(kappa[active]).any():
        return KappaRange(kappa_min=math.inf, kappa_max=math.inf)
    values = kappa[active]
    if np.isfinite(values).all() and values.max() - values.min() <= CONSTANT_RTOL * values.min():
        middle = float(np.median(values))
        return KappaRange(kappa_min=middle, kappa_max=middle)

    def at(t):
        value = float(kappa_profile(A, Sigma, gram_weight, w, horizon, [t])[2][0])
        return kappa_min_guess if math.isnan(value) else value

    def refine(index, sense):
        low = times[max(index - 1, 0)]
        high = times[min(index + 1, points - 1)]
        found = scipy.optimize.minimize_scalar(lambda t: sense * at(t), bounds=(low, high),
                                               method='bounded',
                                               options={'xatol': 1e-10 * horizon})
        return min(sense * kappa[index], sense * found.fun) * sense

    kappa_min_guess = float(np.nanmedian(kappa))
    low = refine(int(np.nanargmin(kappa)), 1.0)
    high = math.inf if not np.isfinite(values).all() else refine(int(np.nanargmax(kappa)), -1.0)
    if high - low <= CONSTANT_RTOL * low:
        high = low = float(np.median(values))
    return KappaRange(kappa_min=float(low), kappa_max=float(high))


def sampled_chain(sampled, effort, w, mode):
    """
    Return the chain of the predicted statistic under one sampled metric.

    Parameters
    ----------
    sampled : SampledGramians
        The solver's cached sampled quantities (chain, both metrics' gains).
    effort : EffortFactor
        The plant's effort factor (``M`` or ``R``).
    w : ndarray, shape (n,)
        Event normal.
    mode : {'zoh', 'discrete'}
        The energy metric.

    Returns
    -------
    chain : StatisticChain
        Normalized by ``s0^2``.
    statistic, directions, rates : ndarray
        Rows ``c_k`` (N, n), ``gain g_k`` (N, m), ``B_d^T g_k`` (N, m).
    weight : ndarray, shape (m, m)
        ``dt M`` or ``M_d``.
    terminal_variance : float
        ``s0^2 = sum_k g_k^T Sigma_d g_k``.

    """
    if mode not in MODES:
        raise ModelError('mode', f'must be one of {", ".join(MODES)}, got {mode!r}')
    discrete = sampled.chain
    if mode == 'zoh':
        gain, weight = sampled.gain_zoh, discrete.sample_time * effort.weight
    else:
        gain, weight = sampled.chain_effort.gain, sampled.chain_effort.weight
    adjoints = adjoint_sequence(discrete.A_d, w, sampled.steps)
    statistic = adjoints @ discrete.A_d
    rates = adjoints @ discrete.B_d
    directions = adjoints @ gain.T
    variance = np.einsum('ki,ij,kj->k', adjoints, discrete.Sigma_d, adjoints)
    total = float(variance.sum())
    gains = np.maximum(np.einsum('ki,ki->k', rates, directions), 0.0)
    chain = StatisticChain(gain=gains / total, variance=variance / total)
    return chain, statistic, directions, rates, weight, total


def terminal_frame(model, horizon_gramians, target, base, w):
    """Return the :class:`Frame` of the predicted statistic at t = 0 (mean, spread, target)."""
    costate = horizon_gramians.transition.T @ w
    variance = float(w @ horizon_gramians.V @ w)
    spread = 0.0
    if model.P0 is not None:
        spread = float(costate @ model.P0 @ costate) / variance
    mean = float(costate @ model.x0)
    return Frame.create(target, base, mean, math.sqrt(variance), spread)


def is_reachable(horizon_gramians, w):
    """Whether ``w^T W_c w`` is resolved to the solver's ACCURACY_RTOL by its factor's bound."""
    _, error = horizon_gramians.W_factor.form(w / np.linalg.norm(w))
    return error <= ACCURACY_RTOL
