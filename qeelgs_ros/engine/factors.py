"""
Square-root factors of PSD matrices with row error bounds, and their algebra.

A Gramian is kept as ``G = U U^T`` (:class:`Factor`) together with a bound of
the rounding error of each row of U.  This module holds what every Gramian
computation shares: the factor of a PSD matrix, the compression of a wide
factor to n columns by QR (Householder, or LAPACK's triangular-pentagonal QR
when one part is already a triangle), the factor of a sum of two Gramians, and
the transport ``P U`` of a factor by a transition matrix with the error each
product adds (``docs/engine.md``).  The perturbation experiment moves each
result by a random relative eps (``generator``).
"""

from dataclasses import dataclass
import math
from typing import Optional

import numpy as np
import scipy.linalg.blas
import scipy.linalg.lapack

__all__ = ['Factor', 'psd_factor']

_EPS = float(np.finfo(float).eps)
#: Block size of the triangular-pentagonal QR.
_QR_BLOCK = 32
# The BLAS and LAPACK routines of the compressions and products, looked up once.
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
