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

from dataclasses import dataclass
import math
from typing import Optional

import numpy as np
import scipy.linalg
import scipy.linalg.blas
import scipy.linalg.lapack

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
#: Block size of the triangular-pentagonal QR.
_QR_BLOCK = 32
# The BLAS and LAPACK routines of the doublings, looked up once.
_trmm = scipy.linalg.blas.dtrmm
_tpqrt = scipy.linalg.lapack.dtpqrt
_geqrf = scipy.linalg.lapack.dgeqrf


def _jitter(array, generator):
    """Return ``array`` with each entry moved by a random relative eps (not without generator)."""
    if generator is None:
        return array
    return array * (1.0 + _EPS * generator.standard_normal(array.shape))


def _row_squares(matrix):
    return np.einsum('ij,ij->i', matrix, matrix) if matrix.size else np.zeros(matrix.shape[0])


def _row_norms(matrix):
    return np.sqrt(_row_squares(matrix))


def _norm(array):
    """Return the 2-norm (Frobenius for a matrix): ``numpy.linalg.norm``'s sum, less overhead."""
    flat = array.ravel(order='K')
    return math.sqrt(float(flat.dot(flat)))


@dataclass(frozen=True)
class Factor:
    """
    A PSD matrix ``G = root root^T`` and bounds of the rounding error of each row of root.

    Attributes
    ----------
    root : ndarray, shape (n, r)
        The factor (lower trapezoidal after a compression).
    row_error : ndarray, shape (n,)
        ``row_error[i]`` bounds the 2-norm of the error of row i of ``root``
        (errors of a row are unchanged by the orthogonal transformations of a
        compression, so they are tracked through every step).
    shared_error : ndarray, shape (n,), optional
        The part of ``row_error`` that comes from the error of the transitions
        ``e^{A t}`` themselves.  It is the same perturbation (of A, in effect) for
        every Gramian of the plant, so in a ratio of two forms much of it cancels;
        :func:`gramian_factors` with ``perturbation`` measures what is left.
    lower : bool
        Whether root is square and lower triangular (the result of a compression),
        which the products and the next compression exploit.

    """

    root: np.ndarray
    row_error: np.ndarray
    shared_error: Optional[np.ndarray] = None
    lower: bool = False

    @property
    def matrix(self):
        """Return ``G`` itself, symmetric PSD, shape (n, n)."""
        return _symmetrize(self.root @ self.root.T)

    def form(self, w, shared=True):
        """
        Return ``(w^T G w, estimated relative error)``.

        With ``y = root^T w`` and ``d = sum_i |w_i| (row_error_i + eps |root_i|)``
        the bound of the error of y, the form ``|y|^2`` is off by at most
        ``2 |y| d + d^2``.  A form that is not positive has an infinite estimate.
        ``shared=False`` leaves out :attr:`shared_error`.
        """
        w = np.asarray(w, dtype=float)
        y = self.root.T @ w
        value = float(y @ y)
        if not value > 0.0:
            return value, math.inf
        errors = self.row_error
        if not shared and self.shared_error is not None:
            errors = np.sqrt(np.maximum(errors ** 2 - self.shared_error ** 2, 0.0))
        weights = np.abs(w)
        deviation = float(weights @ errors) + _EPS * float(weights @ _row_norms(self.root))
        length = math.sqrt(value)
        estimate = (2.0 * length * deviation + deviation * deviation) / value
        return value, estimate + _EPS


def psd_factor(Q):
    """
    Return a :class:`Factor` of a symmetric PSD matrix Q.

    Cholesky when Q is positive definite, otherwise the eigendecomposition
    ``V sqrt(max(lambda, 0))``.
    """
    Q = _symmetrize(np.asarray(Q, dtype=float))
    n = Q.shape[0]
    try:
        root = np.linalg.cholesky(Q)
        error = n * _EPS * _row_norms(root)
    except np.linalg.LinAlgError:
        values, vectors = np.linalg.eigh(Q)
        keep = values > 0.0
        root = vectors[:, keep] * np.sqrt(values[keep])
        scale = math.sqrt(max(float(values[-1]), 0.0)) if values.size else 0.0
        error = n * _EPS * (_row_norms(root) + scale)
    return Factor(root=root, row_error=error)


def _symmetrize(matrix):
    # Halved first, so that entries near the floating-point range do not overflow.
    return 0.5 * matrix + 0.5 * matrix.swapaxes(-1, -2)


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


def _compress(root, row_error, shared_error=None, generator=None, rows=None):
    """
    Return a factor of ``root root^T`` with at most n columns (QR of root^T) and its errors.

    ``rows`` are the row norms of root when the caller has them.
    """
    n, width = root.shape
    if width <= n:
        return Factor(root=root, row_error=row_error, shared_error=shared_error)
    # LAPACK's Householder QR of root^T; R is its upper triangle (n x n, width > n).
    packed = _geqrf(root.T)[0]
    upper = _jitter(np.triu(packed[:n]), generator)
    if rows is None:
        rows = _row_norms(root)
    return Factor(root=upper.T, row_error=np.hypot(row_error, _EPS * rows),
                  shared_error=shared_error, lower=True)


class _Transition:
    """
    A power P of a transition with two bounds of its error dP.

    Componentwise, ``|dP| <= e |P|`` (keeps exact zeros and the structure of
    triangular and nilpotent plants); in norm, ``||dP||_F <= d`` (stays small where
    P contracts, however many squarings).  Each product uses the smaller.
    ``|P|``, its row norms and ``||P||_F`` are formed on first use (the last power
    of a doubling is only read as a matrix).
    """

    def __init__(self, matrix, relative_error, absolute_error, norm=None):
        self.matrix = matrix
        self.relative_error = relative_error
        self.absolute_error = absolute_error
        self._norm = norm
        self._absolute = self._row_norms = None

    @property
    def absolute(self):
        """``|P|``."""
        if self._absolute is None:
            self._absolute = np.abs(self.matrix)
        return self._absolute

    @property
    def norm(self):
        """``||P||_F``."""
        if self._norm is None:
            self._norm = _norm(self.matrix)
        return self._norm

    @property
    def row_norms(self):
        """Row 2-norms of P."""
        if self._row_norms is None:
            self._row_norms = _row_norms(self.matrix)
        return self._row_norms

    @classmethod
    def of(cls, matrix):
        """Return a transition computed to rounding (one eps, componentwise and in norm)."""
        norm = _norm(matrix)
        return cls(matrix, _EPS, _EPS * norm, norm)

    def apply(self, factor, generator=None):
        """Return ``P root`` and its row errors (``generator``: jitter the product)."""
        return self._apply(factor, _row_squares(factor.root), generator)

    def _apply(self, factor, squares, generator):
        """:meth:`apply` with the squared row norms of ``factor.root`` given."""
        if factor.lower:
            # (P L)^T = L^T P^T with L^T upper triangular: half the flops of a product.
            product = _trmm(1.0, factor.root.T, self.matrix.T).T
        else:
            product = self.matrix @ factor.root
        product = _jitter(product, generator)
        rows = np.sqrt(squares)
        absolute, row_norms = self.absolute, self.row_norms
        spread = absolute @ rows
        length = _norm(rows)
        own = np.minimum(self.relative_error * spread, self.absolute_error * length)
        carried = np.minimum(absolute @ factor.row_error, row_norms * _norm(factor.row_error))
        rounding = _EPS * np.minimum(spread, row_norms * length)
        shared = own if factor.shared_error is None else np.hypot(own, np.minimum(
            absolute @ factor.shared_error, row_norms * _norm(factor.shared_error)))
        # Independent rounding sources add in quadrature.
        return Factor(root=product, row_error=np.sqrt(carried ** 2 + own ** 2 + rounding ** 2),
                      shared_error=shared)

    def times(self, other):
        """Return the transition ``self other``."""
        # First order, the errors of the two factors add (a squaring doubles them: the
        # rounding of e^{A tau} acts as a perturbation of A, which the horizon amplifies).
        return _Transition(self.matrix @ other.matrix,
                           self.relative_error + other.relative_error + _EPS,
                           self.norm * other.absolute_error + self.absolute_error * other.norm
                           + _EPS * self.norm * other.norm)


def _summed_errors(first, second):
    """Return the row errors and the shared errors of the sum of two Gramians."""
    error = np.sqrt(first.row_error ** 2 + second.row_error ** 2)
    parts = [part for part in (first.shared_error, second.shared_error) if part is not None]
    if not parts:
        return error, None
    squares = parts[0] ** 2
    return error, np.sqrt(squares + parts[1] ** 2 if len(parts) == 2 else squares)


def _join(first, second, generator=None):
    """Compress ``[first, second]``: the factor of the sum of the two Gramians."""
    error, shared = _summed_errors(first, second)
    if first.lower:
        return _triangle_compress(first.root, second.root, error, shared, generator)
    return _compress(np.concatenate([first.root, second.root], axis=1), error, shared,
                     generator)


def _doubled(gram, step, generator=None):
    """Return the factor of ``G + P G P^T`` (``P = step``): ``_join(gram, step.apply(gram))``."""
    if not gram.lower:
        return _join(gram, step.apply(gram, generator), generator)
    # The row norms of the triangle serve the product's error bound and the compression.
    squares = _row_squares(gram.root)
    image = step._apply(gram, squares, generator)
    error, shared = _summed_errors(gram, image)
    return _triangle_compress(gram.root, image.root, error, shared, generator, squares)


def _triangle_compress(lower, block, row_error, shared_error, generator=None, squares=None):
    """
    Return the factor of ``lower lower^T + block block^T`` for a lower triangle.

    The QR of ``[lower^T; block^T]`` is LAPACK's triangular-pentagonal one
    (``dtpqrt``), which leaves the triangle's zeros alone: only the upper triangle
    of ``lower^T`` is read and written, so R comes back with zeros below its
    diagonal.  ``squares`` are the squared row norms of ``lower`` when the caller
    has them.
    """
    n = lower.shape[0]
    upper = _tpqrt(0, max(1, min(n, _QR_BLOCK)), lower.T, block.T)[0]
    if squares is None:
        squares = np.einsum('ij,ij->i', lower, lower)
    rows = np.sqrt(squares + np.einsum('ij,ij->i', block, block))
    # A C-ordered R (as np.triu would give), so that the factor's layout, and with it the
    # order of every later row sum, is that of a compression by dgeqrf.
    return Factor(root=np.ascontiguousarray(_jitter(upper, generator)).T,
                  row_error=np.hypot(row_error, _EPS * rows), shared_error=shared_error,
                  lower=True)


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
