"""
The quantile-energy equality and its inverse, accurate in the tails and for tiny gaps.

    E_min = (Phi^-1(p1) - Phi^-1(p0))^2 / (2 R_T^2),    R_T^2 = w^T W_c^M w / w^T V w,

where V is the terminal variance of ``w^T X_T`` (including ``Psi P0 Psi^T`` for a
random initial state).  A probability is carried together with its complement
and its quantile, each computed from whichever the caller gave, so that
``q = 1e-12`` keeps all its digits.
"""

import math
from typing import NamedTuple

from scipy.special import ndtr, ndtri

from .errors import ModelError
from .inputs import as_scalar, probability

__all__ = ['gap_error', 'min_energy', 'Probability', 'quantile_gap', 'quantile_reach', 'resolve',
           'SMALL_GAP']

#: Quantile gaps below this are recomputed from the probability difference.
SMALL_GAP = 0.05
_EPS = float(2.0 ** -52)
_SQRT_2PI = math.sqrt(2.0 * math.pi)
# 8-point Gauss-Legendre nodes and weights on [-1, 1].
_GL_NODES = (-0.9602898564975363, -0.7966664774136267, -0.5255324099163290, -0.1834346424956498,
             0.1834346424956498, 0.5255324099163290, 0.7966664774136267, 0.9602898564975363)
_GL_WEIGHTS = (0.1012285362903763, 0.2223810344533745, 0.3137066458778873, 0.3626837833783620,
               0.3626837833783620, 0.3137066458778873, 0.2223810344533745, 0.1012285362903763)


class Probability(NamedTuple):
    """
    A probability ``p``, its complement ``q = 1 - p`` and its quantile ``z = Phi^-1(p)``.

    ``exact`` names the one of the three that was given ('p', 'q' or 'z'); the
    others are derived from it without losing relative accuracy.
    """

    p: float
    q: float
    z: float
    exact: str

    @classmethod
    def from_p(cls, p, field='p'):
        """From a probability in (0, 1)."""
        p = probability(field, p)
        return cls(p, 1.0 - p, float(ndtri(p)), 'p')

    @classmethod
    def from_q(cls, q, field='q'):
        """From a complement ``q = 1 - p`` in (0, 1); exact in the upper tail."""
        q = probability(field, q)
        return cls(1.0 - q, q, -float(ndtri(q)), 'q')

    @classmethod
    def from_z(cls, z):
        """From a quantile (a standardized mean): ``p = Phi(z)``, ``q = Phi(-z)``."""
        return cls(float(ndtr(z)), float(ndtr(-z)), float(z), 'z')


def resolve(name, p=None, q=None):
    """
    Return the :class:`Probability` a caller specified by ``p`` or its complement ``q``.

    ``None`` or 0 means "not given"; when both are given they must agree
    (``|p + q - 1| <= 1e-12``) and the smaller, more precise one is used.

    Returns
    -------
    Probability or None
        None when neither was given.

    """
    complement = f'q{name[1:]}' if name.startswith('p') else f'{name} complement'
    p = None if p is None else as_scalar(name, p)
    q = None if q is None else as_scalar(complement, q)
    given_p = p is not None and p != 0.0
    given_q = q is not None and q != 0.0
    if given_p and given_q:
        p_value = probability(name, p)
        q_value = probability(complement, q)
        if abs(p_value + q_value - 1.0) > 1e-12:
            raise ModelError(name, f'both {name} = {p_value!r} and its complement {q_value!r} '
                             'are given and they do not add up to 1; give one of them')
        if p_value <= q_value:
            return Probability.from_p(p_value, name)
        return Probability.from_q(q_value, complement)
    if given_q:
        return Probability.from_q(q, complement)
    if given_p:
        return Probability.from_p(p, name)
    return None


def _scaled_mass(z, h):
    """
    Return ``int_z^{z+h} phi(t) dt / phi(z)`` by 8-point Gauss-Legendre.

    Scaled by ``phi(z)`` so that far tails (``phi(z)`` near underflow) keep their
    digits; the nodes are exact to rounding for ``|h| <= SMALL_GAP``.
    """
    half = 0.5 * h
    offsets = [half * (1.0 + node) for node in _GL_NODES]
    return half * math.fsum(weight * math.exp(-0.5 * d * (2.0 * z + d))
                            for d, weight in zip(offsets, _GL_WEIGHTS))


def _difference(start, end):
    """``end.p - start.p`` from the representations that carry it exactly."""
    if start.exact == 'q' and end.exact == 'q':
        return start.q - end.q
    if start.exact == 'p' and end.exact == 'p':
        return end.p - start.p
    if min(start.p, end.p) < 0.5:
        return end.p - start.p
    return start.q - end.q


def quantile_gap(start, end):
    """
    Return ``Phi^-1(end) - Phi^-1(start)`` for two :class:`Probability`.

    When the direct difference of quantiles is below :data:`SMALL_GAP` it is
    cancellation-prone (and can even round to 0 for distinct probabilities);
    then the gap h solves ``int_{z0}^{z0+h} phi = p1 - p0`` by Newton's method
    on a Gauss-Legendre mass scaled by ``phi(z0)``, with the probability
    difference taken from the exactly given representations.
    """
    gap = end.z - start.z
    if abs(gap) >= SMALL_GAP:
        return gap
    delta = _difference(start, end)
    if delta == 0.0:
        return 0.0
    z0 = start.z
    # delta / phi(z0), in logarithms so that neither factor under- or overflows.
    log_ratio = math.log(abs(delta)) + 0.5 * z0 * z0 + math.log(_SQRT_2PI)
    if log_ratio > math.log(SMALL_GAP * 4.0):
        return gap
    target = math.copysign(math.exp(log_ratio), delta)
    h = target
    for _ in range(8):
        step = (_scaled_mass(z0, h) - target) / math.exp(-0.5 * h * (2.0 * z0 + h))
        h -= step
        if abs(step) <= 1e-17 * abs(h):
            break
    return h


def gap_error(start, end, gap, z0_error=0.0):
    """
    Return a bound of the absolute error of ``quantile_gap(start, end) = gap``.

    Each quantile carries its own rounding (``eps |z|``, or ``z0_error`` for a
    baseline computed from the model).  A small gap is taken from ``p1 - p0``,
    where a baseline given as a quantile contributes the rounding of
    ``Phi(z0)``, ``eps min(p0, q0)``, divided by the density.
    """
    error = z0_error + 4.0 * _EPS * (abs(start.z) + abs(end.z) + 1.0) * (
        1.0 if abs(gap) >= SMALL_GAP else 0.0)
    if abs(gap) < SMALL_GAP:
        density = math.exp(-0.5 * start.z * start.z) / _SQRT_2PI
        rounded = sum(_EPS * min(item.p, item.q) for item in (start, end) if item.exact == 'z')
        error += 8.0 * _EPS * abs(gap) + (rounded / density if density > 0.0 else math.inf)
    return error


def min_energy(gap, r2):
    """``E_min = gap^2 / (2 R^2)``; ``inf`` when ``R^2 == 0`` and the gap is nonzero."""
    if gap == 0.0:
        return 0.0
    if r2 <= 0.0:
        return math.inf
    ratio = gap / math.sqrt(r2)  # in this order so that gap^2 cannot overflow first
    return 0.5 * ratio * ratio


def quantile_reach(energy, r2):
    """Largest quantile shift ``sqrt(2 E R^2)`` an energy budget E buys."""
    return math.sqrt(2.0) * math.sqrt(energy) * math.sqrt(r2)
