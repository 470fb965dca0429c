"""
Continuous and discrete Gramians as square-root factors, by doubling on the horizon.

Continuous:  ``G(T) = int_0^T e^{A s} Q e^{A^T s} ds`` for PSD ``Q = F F^T``.
Discrete:    ``S(N) = sum_{j=0}^{N-1} P^j Q (P^j)^T``.

Both are kept as factors ``G = U U^T`` (:class:`Factor`), never as the matrix
itself, so that a quadratic form ``w^T G w = |U^T w|^2`` keeps its relative
accuracy when it is tiny against ``||G||`` (a direction that is nearly
unreachable, or the input state of a long integrator chain), and every
Gramian is positive semidefinite by construction.

* Base interval ``tau = T / 2^k`` with ``||A||_1 tau <= 1/2``: the integral is
  a 7-point Gauss-Legendre sum of the PSD terms ``c_i e^{A s_i} Q e^{A^T s_i}``,
  so its factor is ``[sqrt(c_i) e^{A s_i} F]``.  ``e^{A s} F`` is the Taylor
  series of the exponential applied to F (its terms fall by at least half per
  order).  The rule is exact for polynomials of degree 13; the integrand is
  entire with derivatives ``(2 ||A||)^j``, so the remainder is below 1e-19.
* ``k`` doublings ``G(2t) = G(t) + e^{A t} G(t) e^{A^T t}``: the factor of the
  sum is the QR compression of ``[U, e^{At} U]`` (``[U, PU]^T = Q R`` gives
  ``G = R^T R``), which adds nothing that could cancel.
* Discrete sums walk the bits of N: ``S(2a) = S(a) + P^a S(a) P^{aT}``,
  ``S(a + 1) = Q + P S(a) P^T``, each a compression of two factors.

Each factor carries a bound of the rounding error of each of its rows
(:attr:`Factor.row_error`), propagated through every product and compression:
``Factor.form`` returns a quadratic form together with its estimated relative
error (``docs/engine.md``).
"""

import math

import numpy as np
import scipy.linalg
import scipy.linalg.blas
import scipy.linalg.lapack

from .factors import (_compress, _jitter, _join, _norm, _row_norms, _row_squares,
                      _summed_errors, _symmetrize, _Transition, _triangle_compress, Factor,
                      psd_factor)
from .threads import blas_threads_for

__all__ = ['BASE_NORM', 'discrete_gramian', 'discrete_gramian_factors', 'discrete_gramians',
           'doublings', 'Factor', 'gramian', 'gramian_factors', 'gramians', 'psd_factor']

#: Largest ``||A||_1 * tau`` on the base interval before doubling.
BASE_NORM = 0.5
_EPS = float(np.finfo(float).eps)
#: Gauss-Legendre nodes and weights of the base interval, on [0, 1].
_NODES, _WEIGHTS = (0.5 * (part + 1.0 if index == 0 else part)
                    for index, part in enumerate(np.polynomial.legendre.leggauss(7)))
#: Taylor terms of ``e^{A s}``, ``s <= tau``: ``BASE_NORM^j / j!`` is below eps / 1e4 after these.
_TAYLOR_TERMS = next(j for j in range(1, 60)
                     if BASE_NORM ** j / math.factorial(j) < 1e-4 * _EPS)


def _base_interval(A, horizon):
    """Return (tau, doublings) with ``tau * 2**doublings == horizon``."""
    norm = float(np.abs(A).sum(axis=0).max()) if A.size else 0.0
    if norm * horizon <= BASE_NORM:
        return horizon, 0
    doublings = int(math.ceil(math.log2(norm * horizon / BASE_NORM)))
    return math.ldexp(horizon, -doublings), doublings


def doublings(A, horizon):
    """Return the number of doublings k used on ``[0, horizon]`` (``||A||_1 T / 2^k <= 1/2``)."""
    return _base_interval(np.asarray(A, dtype=float), horizon)[1]


def _doubled(gram, step, generator=None):
    """Return the factor of ``G + P G P^T`` (``P = step``): ``_join(gram, step.apply(gram))``."""
    if not gram.lower:
        return _join(gram, step.apply(gram, generator), generator)
    # The row norms of the triangle serve the product's error bound and the compression.
    squares = _row_squares(gram.root)
    image = step._apply(gram, squares, generator)
    error, shared = _summed_errors(gram, image)
    return _triangle_compress(gram.root, image.root, error, shared, generator, squares)


def _base_factors(A, factors, tau, generator=None):
    """
    Factors of ``int_0^tau e^{As} F F^T e^{A^T s} ds`` by Gauss-Legendre on Taylor terms.

    One Taylor series for all weights: their factors side by side.
    """
    n = A.shape[0]
    widths = [factor.root.shape[1] for factor in factors]
    width = sum(widths)
    terms = [_jitter(np.concatenate([factor.root for factor in factors], axis=1), generator)]
    # Columns 2i: the errors of F_i carried through |A tau|^j / j!; columns 2i + 1: |F_i|'s
    # rows the same way, which bound the rows of the terms (for their rounding).
    spread = [np.column_stack([column for factor in factors
                               for column in (factor.row_error, _row_norms(factor.root))])]
    absolute = np.abs(A) * tau
    for order in range(1, _TAYLOR_TERMS + 1):
        term = (A @ terms[-1]) * (tau / order)
        if not term.any():
            break
        terms.append(term)
        spread.append(absolute @ spread[-1] / order)
    # Horner in the node s = x tau: sum_j x^j (A tau)^j F / j!.
    stack = np.stack(terms).reshape(len(terms), n * width)
    powers = _NODES[:, None] ** np.arange(len(terms))[None, :]
    blocks = ((powers * np.sqrt(_WEIGHTS * tau)[:, None]) @ stack).reshape(
        len(_NODES), n, width).transpose(1, 0, 2)
    carried = sum(spread)
    grams = []
    offset = 0
    for index, (factor, size) in enumerate(zip(factors, widths)):
        # Componentwise through |A|, or in norm (||e^{As}||_1 <= e^{BASE_NORM}): the smaller.
        propagated = np.minimum(carried[:, 2 * index],
                                math.exp(BASE_NORM) * _norm(factor.row_error))
        rounding = _EPS * carried[:, 2 * index + 1]
        error = math.sqrt(tau) * (propagated + rounding)
        block = blocks[:, :, offset:offset + size].reshape(n, len(_NODES) * size)
        grams.append(_compress(_jitter(block, generator), error, generator=generator))
        offset += size
    return grams


def gramian_factors(A, factors, horizon, perturbation=None):
    """
    Factored continuous Gramians of several weights on ``[0, horizon]``.

    Parameters
    ----------
    A : ndarray, shape (n, n)
        Drift matrix [1/s].
    factors : sequence of Factor
        Factors of the PSD weights ``Q_i = F_i F_i^T`` (e.g. of Sigma and ``B M^+ B^T``).
    horizon : float
        T > 0 [s].
    perturbation : numpy.random.Generator, optional
        When given, the result of every step (the base factors, ``e^{A tau}`` and
        each square, each product and compression) is moved by a random relative
        eps in each entry, the size of its own rounding: a run-time experiment
        that shows how much rounding moves a ratio of forms (the errors of the
        two Gramians are correlated, so the ratio is often far more accurate than
        the sum of the forms' bounds).

    Returns
    -------
    transition : ndarray, shape (n, n)
        ``e^{A T}``.
    grams : list of Factor
        Factors of ``G_i = int_0^T e^{A s} Q_i e^{A^T s} ds``.

    """
    A = np.asarray(A, dtype=float)
    with blas_threads_for(A.shape[0]):
        tau, count = _base_interval(A, horizon)
        step = _Transition.of(_jitter(scipy.linalg.expm(A * tau), perturbation))
        grams = _base_factors(A, list(factors), tau, perturbation) if factors else []
        for _ in range(count):
            grams = [_doubled(gram, step, perturbation) for gram in grams]
            step = step.times(step)
            if perturbation is not None:
                step = _Transition.of(_jitter(step.matrix, perturbation))
        return step.matrix, grams


def discrete_gramian_factors(F, factors, steps):
    """
    Factored discrete Gramians ``S_i = sum_{j<N} F^j Q_i (F^j)^T`` by binary doubling.

    Walks the bits of N from the most significant: doubling ``S(2a) = S(a) +
    F^a S(a) F^{aT}`` and increment ``S(a+1) = Q + F S(a) F^T``, each a QR
    compression of two factors; cost ``O(n^3 log N)``.

    Parameters
    ----------
    F : ndarray, shape (n, n)
        One-step transition (``A_d``).
    factors : sequence of Factor
        Factors of the PSD weights.
    steps : int
        N >= 1.

    Returns
    -------
    power : ndarray, shape (n, n)
        ``F^N``.
    grams : list of Factor

    """
    F = np.asarray(F, dtype=float)
    if steps < 1:
        raise ValueError('steps must be >= 1')
    with blas_threads_for(F.shape[0]):
        one = _Transition.of(F)
        power = one
        grams = list(factors)
        for bit in bin(int(steps))[3:]:
            grams = [_doubled(gram, power) for gram in grams]
            power = power.times(power)
            if bit == '1':
                grams = [_join(base, one.apply(gram)) for base, gram in zip(factors, grams)]
                power = one.times(power)
        return power.matrix, grams


def _signed_factors(Qs):
    """Factors of the positive and the negative part of each symmetric Q, in that order."""
    positive, negative = [], []
    for Q in Qs:
        Q = _symmetrize(np.asarray(Q, dtype=float))
        values = np.linalg.eigvalsh(Q) if Q.size else np.zeros(0)
        if values.size and values[0] < 0.0:
            values, vectors = np.linalg.eigh(Q)
            positive.append(psd_factor((vectors * np.maximum(values, 0.0)) @ vectors.T))
            negative.append(psd_factor((vectors * np.maximum(-values, 0.0)) @ vectors.T))
        else:
            positive.append(psd_factor(Q))
            negative.append(None)
    return positive + [item for item in negative if item is not None], negative


def _signed_sums(grams, negative):
    """Return the Gramians of the signed weights: positive part minus negative part."""
    count = len(negative)
    matrices = [gram.matrix for gram in grams[:count]]
    rest = iter(grams[count:])
    return [matrix - next(rest).matrix if part is not None else matrix
            for matrix, part in zip(matrices, negative)]


def gramians(A, Qs, horizon):
    """
    Continuous Gramians of several dense PSD weights on ``[0, horizon]``.

    The matrices of :func:`gramian_factors` applied to :func:`psd_factor` of each Q.

    Returns
    -------
    transition : ndarray, shape (n, n)
        ``e^{A T}``.
    grams : list of ndarray, shape (n, n)
        The Gramians, symmetric PSD.

    """
    factors, negative = _signed_factors(Qs)
    transition, grams = gramian_factors(A, factors, horizon)
    return transition, _signed_sums(grams, negative)


def gramian(A, Q, horizon):
    """
    Continuous Gramian ``int_0^T e^{A s} Q e^{A^T s} ds``; see :func:`gramians`.

    Returns
    -------
    ndarray, shape (n, n)

    """
    return gramians(A, [Q], horizon)[1][0]


def discrete_gramians(F, Qs, steps):
    """
    Discrete Gramians ``S_i = sum_{j<N} F^j Q_i (F^j)^T`` of dense PSD weights.

    The matrices of :func:`discrete_gramian_factors`.

    Returns
    -------
    power : ndarray, shape (n, n)
        ``F^N``.
    grams : list of ndarray, shape (n, n)

    """
    factors, negative = _signed_factors(Qs)
    power, grams = discrete_gramian_factors(F, factors, steps)
    return power, _signed_sums(grams, negative)


def discrete_gramian(F, Q, steps):
    """Discrete Gramian ``sum_{j<N} F^j Q (F^j)^T``; see :func:`discrete_gramians`."""
    return discrete_gramians(F, [Q], steps)[1][0]
