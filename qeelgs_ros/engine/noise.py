"""
The noise covariance Sigma: its factor, its rank, and whether an input stays in its range.

Sigma may be positive semidefinite (noise on some states only).  Its rank is decided on
the correlation matrix ``D^-1/2 Sigma D^-1/2`` (``D = diag(Sigma)``), so that only
cancellation makes a rank, never a small noise level; a positive definite Sigma keeps its
Cholesky factor.  Without an explicit effort weight, range(B) must lie in range(Sigma):
then ``M = B^T Sigma^+ B`` is the divergence of the path laws (Girsanov's drift
``Sigma^{1/2} theta`` with ``theta = (Sigma^{1/2})^+ B u``); otherwise an input moves the
state where no noise acts and its divergence is infinite.
"""

import functools
import math

import numpy as np
import scipy.linalg

from .errors import ModelError, NumericalLimitError
from .factors import Factor

__all__ = ['CANCELLATION_FLOOR', 'factor_rank_floor', 'noise_cut', 'noise_factor',
           'NOISE_RANK_RTOL', 'range_excess', 'range_refusal', 'resolved_triangle', 'whitening']

#: Relative eigenvalue threshold of the noise: a direction of Sigma's correlation matrix
#: (or a Cholesky pivot, relative to its diagonal entry) counts when it exceeds
#: ``k * eps`` times the largest (k coordinates).  Only cancellation makes a rank,
#: never a small noise level: the rule is the same in any units of the coordinates.
NOISE_RANK_RTOL = float(np.finfo(float).eps)
#: Smallest relative Cholesky pivot (times n) at which the factor's row errors still cover
#: the rounding of Sigma: below, a form along the cancellation can be off by ``n eps /
#: pivot`` relative, more than they say, and :func:`noise_cut` adds the backward error.
CANCELLATION_FLOOR = 1e-3
_EPS = float(np.finfo(float).eps)


def _symmetric_part(matrix):
    """Return ``(X + X^T) / 2``, halved first so that entries near the range do not overflow."""
    return 0.5 * matrix + 0.5 * matrix.T


def _row_norms(matrix):
    return np.linalg.norm(matrix, axis=1) if matrix.size else np.zeros(matrix.shape[0])


def noise_factor(Sigma, field='system.Sigma'):
    """
    Return a :class:`Factor` ``F F^T = Sigma`` of a PSD noise covariance, or raise ModelError.

    Positive definite (every Cholesky pivot above the rounding level of its own
    diagonal entry, :func:`resolved_triangle`): the Cholesky factor, shape (n, n).
    Otherwise the factor of rank r < n of :func:`_correlation_factor`, shape (n, r).
    Memoized per Sigma (the model's checks and its Gramians ask for the same one); the
    arrays of the factor are read-only.
    """
    Sigma = np.ascontiguousarray(Sigma, dtype=float)
    return _noise_factor(Sigma.tobytes(), Sigma.shape[0], field)


@functools.lru_cache(maxsize=8)
def _noise_factor(data, n, field):
    Sigma = np.frombuffer(data, dtype=float).reshape(n, n)
    factor = _factor_of_noise(Sigma, field)
    for array in (factor.root, factor.row_error):
        array.setflags(write=False)
    return factor


def _factor_of_noise(Sigma, field):
    """Return the factor of :func:`noise_factor` (not memoized)."""
    try:
        with np.errstate(over='ignore', invalid='ignore'):
            lower = np.linalg.cholesky(Sigma)
    except np.linalg.LinAlgError:
        lower = None
    if lower is not None and not np.isfinite(lower).all():
        raise NumericalLimitError(field, 'overflows: its Cholesky factor exceeds the '
                                  'floating-point range')
    if lower is not None and resolved_triangle(lower):
        return Factor(lower, Sigma.shape[0] * _EPS * _row_norms(lower))
    with np.errstate(over='ignore', invalid='ignore'):
        factor, _ = _correlation_factor(Sigma)
    if not factor.root.size:
        raise ModelError(field, 'is zero: without noise every event has probability 0 or 1; '
                         'it must be positive definite or a nonzero positive semidefinite matrix')
    if not (np.isfinite(factor.root).all() and np.isfinite(factor.row_error).all()):
        raise NumericalLimitError(field, 'overflows: its factor exceeds the floating-point range')
    return factor


def resolved_triangle(lower):
    """
    Whether a lower-triangular factor is nonsingular beyond rounding.

    Every pivot must exceed the rounding level of its own row: ``L_ii^2 > n eps |L_i|^2``
    (``|L_i|^2 = Sigma_ii``).  A pivot that cancels to that level is a rank the data
    cannot tell from zero; a small noise level on its own is no reason to cut (the
    rule is unchanged when the coordinates are rescaled).
    """
    n = lower.shape[0]
    if lower.shape != (n, n) or np.triu(lower, 1).any():
        return False
    rows = _row_norms(lower) ** 2
    with np.errstate(over='ignore', invalid='ignore', divide='ignore'):
        return bool(np.all(np.diag(lower) ** 2 > n * NOISE_RANK_RTOL * rows) and np.all(
            rows > 0.0))


def _correlation_factor(Sigma):
    """
    Return the rank-revealing :class:`Factor` of a PSD Sigma and the level it cut.

    With ``D = diag(Sigma)`` and the correlation matrix ``C = D^-1/2 Sigma D^-1/2`` of
    the coordinates with ``D_i > 0`` (the others carry no noise: their rows are zero),
    ``C = V diag(lambda) V^T`` and the eigenvalues above ``k eps lambda_max`` (k
    coordinates, the rule of ``numpy.linalg.matrix_rank``) are kept:
    ``F = D^1/2 V_r diag(lambda_r)^1/2``, shape (n, r).  Deciding on C, not on Sigma,
    makes the rank independent of the units of each coordinate: only cancellation
    counts, never a small noise level.  The row error is ``k eps (|F_i| + lambda_max /
    sqrt(lambda_r))`` scaled by ``D_i^1/2`` (an eigenvector is known to
    ``eps lambda_max / gap``).  The level is 0 when nothing was cut, else
    ``k eps lambda_max max(D)``: the dropped part of Sigma lies below it times I.
    """
    n = Sigma.shape[0]
    diagonal = np.diag(Sigma)
    noisy = np.flatnonzero(diagonal > 0.0)
    error = np.zeros(n)
    if not noisy.size:
        return Factor(np.zeros((n, 0)), error), 0.0
    scale = np.sqrt(diagonal[noisy])
    correlation = Sigma[np.ix_(noisy, noisy)] / scale[:, None] / scale[None, :]
    values, vectors = np.linalg.eigh(_symmetric_part(correlation))
    count = noisy.size
    cut = count * NOISE_RANK_RTOL * float(values[-1])
    keep = values > cut
    scaled = vectors[:, keep] * np.sqrt(values[keep])
    scaled_error = count * _EPS * (_row_norms(scaled) + float(values[-1]) / math.sqrt(
        float(values[keep][0])))
    root = np.zeros((n, scaled.shape[1]))
    root[noisy] = scale[:, None] * scaled
    error[noisy] = scale * scaled_error
    level = 0.0 if keep.all() else cut * float(diagonal[noisy].max())
    return Factor(root, error), level


def noise_cut(Sigma):
    """
    Return a level ``c`` with ``|x^T (Sigma - F F^T) x| <= c |x|^2`` beyond the row errors.

    ``F`` is :func:`noise_factor`'s.  For a singular Sigma it is the part the rank
    decision dropped (eigenvalues of the correlation matrix decided to be rounding):
    ``0 <= S <= c I``.  For a positive definite Sigma whose Cholesky pivots cancel
    (smallest relative pivot below :data:`CANCELLATION_FLOOR`) it is the backward error
    ``(n + 1) n eps max(diag Sigma)`` of the factorization, which the row errors (``n eps
    |L_i|``) do not cover in the directions of the cancellation; 0 otherwise.  Memoized
    per Sigma (every query asks it).
    """
    Sigma = np.ascontiguousarray(Sigma, dtype=float)
    return _noise_cut(Sigma.tobytes(), Sigma.shape[0])


@functools.lru_cache(maxsize=8)
def _noise_cut(data, n):
    Sigma = np.frombuffer(data, dtype=float).reshape(n, n)
    try:
        lower = np.linalg.cholesky(Sigma)
    except np.linalg.LinAlgError:
        lower = None
    if lower is not None and resolved_triangle(lower):
        rows = _row_norms(lower) ** 2
        smallest = float(np.min(np.diag(lower) ** 2 / rows))
        if smallest >= CANCELLATION_FLOOR * n:
            return 0.0
        return (n + 1) * n * _EPS * float(np.diag(Sigma).max())
    with np.errstate(over='ignore', invalid='ignore'):
        return _correlation_factor(Sigma)[1]


def range_excess(sigma_root, B, input_error=0.0):
    """
    Return ``(outside, tolerance)``: how far range(B) leaves range(Sigma), relative to |B|.

    ``outside = sigma_max((I - P) B) / sigma_max(B)`` with P the orthogonal projector
    onto the range of the factor.  The tolerance is the rank rule of B
    (``max(n, m) eps``, :data:`M_RANK_RTOL`) widened by what the factor's row errors
    allow the subspace to move (their largest relative size times the factor's
    condition number), and by ``input_error / |B|`` for a computed B: below it, the
    excess is rounding of B or of Sigma's range.
    """
    B = np.asarray(B, dtype=float)
    root = sigma_root.root
    n, m = B.shape
    top = float(np.linalg.norm(B, 2)) if B.size else 0.0
    if top == 0.0:
        return 0.0, 0.0
    basis, singular, _ = np.linalg.svd(root, full_matrices=False)
    rank = int(np.count_nonzero(singular > factor_rank_floor(root, singular)))
    basis = basis[:, :rank]
    residual = B - basis @ (basis.T @ B)
    outside = float(np.linalg.norm(residual, 2)) / top
    rows = _row_norms(root)
    relative = np.divide(sigma_root.row_error, rows, out=np.zeros_like(rows), where=rows > 0.0)
    condition = float(singular[0] / singular[rank - 1]) if rank else 1.0
    tolerance = (max(n, m) * _EPS + float(relative.max(initial=0.0)) * condition
                 + input_error / top)
    return outside, tolerance


def factor_rank_floor(root, singular):
    """
    Return the level below which a singular value of the factor ``root`` is rounding.

    The factor is already cut at the rank rule of :func:`noise_factor`; what is left
    below ``max(shape) eps sigma_1`` is the rounding of its exact zeros (LAPACK
    builds differ: 0 or 1e-17), never noise.
    """
    return max(root.shape) * _EPS * (float(singular[0]) if singular.size else 0.0)


def whitening(sigma_root):
    """
    Return ``X -> L^-1 X`` for a nonsingular lower-triangular factor, else ``X -> F^+ X``.

    ``F^+ X`` is the minimum-norm solution of ``F Y = X``; for X in range(F),
    ``X^T Sigma^+ X = |F^+ X|^2``.  The pseudo-inverse cuts the singular values of the
    row-scaled factor at the rank rule of :func:`noise_factor` (rows of zero norm are
    the coordinates without noise).
    """
    root = sigma_root.root
    if resolved_triangle(root):
        return lambda X: scipy.linalg.solve_triangular(root, X, lower=True)
    rows = _row_norms(root)
    scale = np.where(rows > 0.0, rows, 1.0)
    left, singular, right_t = np.linalg.svd(root / scale[:, None], full_matrices=False)
    keep = singular > max(root.shape) * NOISE_RANK_RTOL * (singular[0] if singular.size else 0.0)
    left, singular, right_t = left[:, keep], singular[keep], right_t[keep]
    # F = D U s V^T with D the row norms: F^+ X = V s^-1 U^T D^-1 X for X in range(F).
    return lambda X: right_t.T @ ((left.T @ (X / scale[:, None])) / singular[:, None])


def range_refusal(rank, n, outside, tolerance):
    """Return why a singular Sigma whose range does not hold range(B) is refused without R."""
    return (f'is only positive semidefinite (rank {rank} of {n}) and range(B) is not inside '
            f'range(Sigma): B has a part {outside:.3g} (relative to |B|) outside it, above the '
            f'rounding tolerance {tolerance:.2g}; that input would move the state where no '
            'noise acts, so B^T Sigma^+ B would price it at zero while its divergence is '
            'infinite; give an explicit effort weight system.R, or make Sigma positive '
            'definite')
