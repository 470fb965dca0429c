"""
Matched-filter controls: continuous ``u*(t)``, the optimal ZOH sequences, effort factors.

Continuous (Theorem 1):  ``u*(s) = beta K e^{A^T (T - s)} w`` with ``K = M^+ B^T``.
Sampled, metric ``zoh`` (true continuous energy of a piecewise-constant input,
``1/2 sum_k dt U_k^T M U_k``):  ``U_k = lambda M^+ B_d^T g_k / dt``.
Sampled, metric ``discrete`` (Theorem 2, the chain's KL with
``M_d = B_d^T Sigma_d^-1 B_d``):  ``U_k = lambda M_d^+ B_d^T g_k``.
Here ``g_k = (A_d^T)^{N-1-k} w`` and lambda fixes the terminal mean shift.
"""

from dataclasses import dataclass
import math

import numpy as np
import scipy.linalg

from .errors import ModelError, NumericalLimitError
from .factors import Factor
from .inputs import numbers
# noise_factor is re-exported: callers import it from this module too.
from .noise import (factor_rank_floor, noise_factor, range_excess, range_refusal,
                    resolved_triangle, whitening)

__all__ = ['adjoint_sequence', 'ContinuousControl', 'effort_factor', 'EffortFactor',
           'input_rank', 'M_RANK_RTOL', 'noise_factor', 'quadratic_sum', 'zoh_sequence']

#: Relative singular-value threshold of the input matrix: a direction of range(B) counts
#: when its singular value exceeds ``max(n, m) * eps * sigma_max(B)`` (the rule of
#: ``numpy.linalg.matrix_rank``).  Rank is a property of B, never of the noise.
M_RANK_RTOL = float(np.finfo(float).eps)
_EPS = float(np.finfo(float).eps)
#: Largest number of rows computed at once by :func:`adjoint_sequence`.
_CHUNK_ROWS = 1 << 16


@dataclass(frozen=True)
class EffortFactor:
    """
    The effort weight W (M or R) and what the Gramians and filters need of it.

    Attributes
    ----------
    weight : ndarray, shape (m, m)
        W itself (``M = B^T Sigma^-1 B``, or R).
    weight_root : ndarray, shape (k, m)
        ``G`` with ``W = G^T G`` (``L^-1 B`` with ``Sigma = L L^T``, or ``L_R^T``):
        an energy ``1/2 u^T W u = 1/2 |G u|^2`` keeps its digits however W is conditioned.
    pinv : ndarray, shape (m, m)
        ``W^+``.
    pinv_root : ndarray, shape (m, r)
        ``P`` with ``W^+ = P P^T``.
    gram_weight : ndarray, shape (n, n)
        ``B W^+ B^T``, symmetric PSD: the Q of the controllability Gramian.
    root : Factor
        Its factor, ``gram_weight = root.root root.root^T``, with row error bounds.
    input_root : ndarray, shape (n, r)
        ``B P``, also a factor of ``gram_weight`` (for ``B_d = Gamma B``:
        ``B_d W^+ B_d^T = (Gamma B P)(Gamma B P)^T`` without forming ``W^+``).
    gain : ndarray, shape (m, n)
        ``W^+ B^T``.
    rank : int
        Rank of W: the rank of B (for M), or m (for R).

    """

    weight: np.ndarray
    weight_root: np.ndarray
    pinv: np.ndarray
    pinv_root: np.ndarray
    gram_weight: np.ndarray
    root: Factor
    input_root: np.ndarray
    gain: np.ndarray
    rank: int


def input_rank(singular, shape):
    """Return the numerical rank of a matrix of this shape and these singular values."""
    if not singular.size or not singular[0] > 0.0:
        return 0
    return int(np.count_nonzero(singular > max(shape) * M_RANK_RTOL * singular[0]))


def _symmetric_part(matrix):
    """Return ``(X + X^T) / 2``, halved first so that entries near the range do not overflow."""
    return 0.5 * matrix + 0.5 * matrix.T


def _row_norms(matrix):
    return np.linalg.norm(matrix, axis=1) if matrix.size else np.zeros(matrix.shape[0])


def _weighted_effort(B, R):
    """Return the effort factor of an SPD weight R: ``B R^-1 B^T = (B L_R^-T)(B L_R^-T)^T``."""
    lower = np.linalg.cholesky(R)
    inverse = scipy.linalg.solve_triangular(lower, np.eye(R.shape[0]), lower=True)
    root = B @ inverse.T
    # The Cholesky factor is exact for R + dR with |dR| <= eps |L||L^T|, which moves R^-1
    # by up to eps cond(R) relative; Skeel's condition bounds the rounding of the solve.
    skeel = float(np.abs(np.abs(inverse) @ np.abs(lower)).sum(axis=1).max())
    values = np.linalg.eigvalsh(R)
    skeel += float(values[-1] / values[0]) if values[0] > 0.0 else math.inf
    pinv = inverse.T @ inverse
    return EffortFactor(weight=np.array(R), weight_root=lower.T.copy(),
                        pinv=_symmetric_part(pinv), pinv_root=inverse.T.copy(),
                        gram_weight=root @ root.T,
                        root=Factor(root, (R.shape[0] + skeel) * _EPS * _row_norms(root)),
                        input_root=root,
                        gain=pinv @ B.T, rank=R.shape[0])


def _admissible_inputs(sigma_root, B, field, input_error):
    """
    Return None when range(B) lies in range(Sigma), else a basis of the inputs that keep it there.

    For the plant's own Sigma (``field == 'system.Sigma'``) a B that leaves it is refused
    (:func:`range_refusal`).  For the sampled chain (an explicit R lets B leave range(Sigma),
    and ``Sigma_d`` may be singular where A never spreads the noise) the inputs U with
    ``B_d U`` outside range(Sigma_d) have an infinite divergence and are never optimal: the
    discrete metric is the least divergence over the others, the null space Z of
    ``(I - P) B_d`` (singular values at most the tolerance times ``|B_d|``).
    """
    outside, tolerance = range_excess(sigma_root, B, input_error)
    if not outside > tolerance:
        return None
    if field == 'system.Sigma':
        raise ModelError(field, range_refusal(sigma_root.root.shape[1], B.shape[0], outside,
                                              tolerance))
    basis, singular, _ = np.linalg.svd(sigma_root.root, full_matrices=False)
    basis = basis[:, singular > factor_rank_floor(sigma_root.root, singular)]
    residual = B - basis @ (basis.T @ B)
    _, values, right_t = np.linalg.svd(residual, full_matrices=True)
    top = float(np.linalg.norm(B, 2))
    small = np.ones(B.shape[1], dtype=bool)
    small[:values.size] = values <= tolerance * top
    return right_t[small].T


def _restricted_effort(B, admissible, whiten, sigma_root, input_error):
    """Return the :class:`EffortFactor` of the inputs ``U = Z V`` (Z admissible), in terms of U."""
    n, m = B.shape
    with np.errstate(over='ignore', invalid='ignore', divide='ignore'):
        whitened = whiten(B)
        weight = whitened.T @ whitened
    if not admissible.shape[1]:
        return EffortFactor(weight=_symmetric_part(weight), weight_root=whitened,
                            pinv=np.zeros((m, m)), pinv_root=np.zeros((m, 0)),
                            gram_weight=np.zeros((n, n)),
                            root=Factor(np.zeros((n, 0)), np.zeros(n)),
                            input_root=np.zeros((n, 0)), gain=np.zeros((m, n)), rank=0)
    # The admissible part lies in range(Sigma) to the tolerance: the ordinary construction.
    inner = _effort_in_range(B @ admissible, whiten, sigma_root, input_error)
    pinv_root = admissible @ inner.pinv_root
    return EffortFactor(weight=_symmetric_part(weight), weight_root=whitened,
                        pinv=_symmetric_part(pinv_root @ pinv_root.T), pinv_root=pinv_root,
                        gram_weight=inner.gram_weight, root=inner.root,
                        input_root=inner.input_root, gain=admissible @ inner.gain,
                        rank=inner.rank)


def effort_factor(B, Sigma, R=None, field='system.Sigma', sigma_root=None, input_error=0.0):
    """
    Build the :class:`EffortFactor` of ``M = B^T Sigma^-1 B`` (or of an SPD ``R``).

    The rank r is decided from B alone (:func:`input_rank` on its singular
    values).  With ``B = Q_r C`` (``Q_r`` an orthonormal basis of range(B), C of
    full row rank), ``Sigma = L L^T`` and the QR factorization
    ``L^-1 Q_r = U S``, the Sigma-weighted projection onto range(B) is

        B M^+ B^T = Q_r (Q_r^T Sigma^-1 Q_r)^-1 Q_r^T = (Q_r S^-1)(Q_r S^-1)^T,

    and ``M^+ = P P^T`` with ``P = C^+ S^-1``; nothing is cut on the spread of
    ``L^-1 B``, whose small singular values are the cheapest inputs.  For
    ``r = n`` the projection is the identity and ``B M^+ B^T = Sigma`` exactly.

    Parameters
    ----------
    B : ndarray, shape (n, m)
        Input matrix (its rank is the rank of M).
    Sigma : ndarray, shape (n, n)
        PSD noise covariance rate (its factor may be given as ``sigma_root``).  When it
        is singular, range(B) must lie in range(Sigma) (:func:`range_excess`); then
        ``L^-1`` below is the pseudo-inverse ``F^+`` of its factor.
    R : ndarray, shape (m, m), optional
        SPD effort weight replacing M.
    field : str
        Field named when Sigma cannot be factored.
    sigma_root : Factor, optional
        Factor of Sigma with its row errors (lower triangular when Sigma is positive
        definite, :func:`noise_factor`).
    input_error : float
        Bound of the error of each row of B (0 for a given B; the rounding of a
        computed ``B_d``): range(B) is then known only to ``input_error / sigma_r(B)``.

    """
    B = np.asarray(B, dtype=float)
    if R is not None:
        return _weighted_effort(B, R)
    if sigma_root is None:
        sigma_root = noise_factor(Sigma, field)
    lower = sigma_root.root
    n, m = B.shape
    whiten = whitening(sigma_root)
    if not resolved_triangle(lower):
        admissible = _admissible_inputs(sigma_root, B, field, input_error)
        if admissible is not None:
            return _restricted_effort(B, admissible, whiten, sigma_root, input_error)
    return _effort_in_range(B, whiten, sigma_root, input_error)


def _solve_transposed(upper, rhs):
    """Return ``upper^-T rhs``; NaN where ``upper`` is exactly singular (as newer scipy gives)."""
    try:
        return scipy.linalg.solve_triangular(upper, rhs, trans='T')
    except np.linalg.LinAlgError:  # scipy < 1.12 raises on a zero pivot
        return np.full(np.shape(rhs), np.nan)


def _effort_in_range(B, whiten, sigma_root, input_error):
    """Return the :class:`EffortFactor` of ``M = B^T Sigma^+ B``, range(B) in range(Sigma)."""
    lower = sigma_root.root
    n, m = B.shape
    with np.errstate(over='ignore', invalid='ignore', divide='ignore'):
        whitened = whiten(B)
        weight = whitened.T @ whitened
    if not (np.isfinite(whitened).all() and np.isfinite(weight).all()):
        raise NumericalLimitError('system.B', 'the effort weight B^T Sigma^-1 B overflows '
                                  '(B is too large for the noise level Sigma); rescale the input')
    left, singular, right_t = np.linalg.svd(B, full_matrices=False)
    rank = input_rank(singular, B.shape)
    if rank == 0:
        return EffortFactor(weight=_symmetric_part(weight), weight_root=whitened,
                            pinv=np.zeros((m, m)), pinv_root=np.zeros((m, 0)),
                            gram_weight=np.zeros((n, n)),
                            root=Factor(np.zeros((n, 0)), np.zeros(n)),
                            input_root=np.zeros((n, 0)), gain=np.zeros((m, n)),
                            rank=0)
    basis = whiten(left[:, :rank])
    _, upper = np.linalg.qr(basis)
    with np.errstate(over='ignore', divide='ignore', invalid='ignore'):
        projected = _solve_transposed(upper, left[:, :rank].T).T
        factor = _solve_transposed(upper, (right_t[:rank].T / singular[:rank]).T).T
        pinv = factor @ factor.T
        gain = factor @ projected.T
    if rank == n and resolved_triangle(lower):
        # range(B) is everything: B M^+ B^T = Sigma, with Sigma's own factor.
        root = sigma_root
    else:
        # The subspace range(B) is known to eps sigma_1 / sigma_r; the QR of L^-1 Q_r to eps
        # times the condition of its column-equilibrated triangle.
        balanced = np.linalg.svd(upper / np.linalg.norm(upper, axis=0), compute_uv=False)
        conditioning = (singular[0] / singular[rank - 1] + balanced[0] / balanced[-1]
                        + input_error / (_EPS * singular[rank - 1]))
        sigma_rows = _row_norms(lower)
        # Errors of Sigma's factor carry into Q_r S^-1 (times the conditioning of the QR), errors
        # of the rows of a computed B into Q_r = B V_r / s_r and so into Q_r S^-1.
        with np.errstate(divide='ignore', invalid='ignore'):
            relative = np.where(sigma_rows > 0.0, sigma_root.row_error / sigma_rows, 0.0)
        inherited = np.hypot(float(relative.max()) * (1.0 + balanced[0] / balanced[-1])
                             * _row_norms(projected),
                             input_error * float(np.linalg.norm(factor, 2)))
        root = Factor(projected, np.hypot((n + conditioning) * _EPS * _row_norms(projected),
                                          inherited))
    if not all(np.isfinite(x).all() for x in (root.root, pinv, gain)):
        raise NumericalLimitError('system.B', 'the effort weight B^T Sigma^-1 B is outside '
                                  'the floating-point range (singular values of B from '
                                  f'{singular[rank - 1]:.3g} to {singular[0]:.3g}); rescale '
                                  'the input')
    return EffortFactor(weight=_symmetric_part(weight), weight_root=whitened,
                        pinv=_symmetric_part(pinv), pinv_root=factor,
                        gram_weight=root.matrix, root=root, input_root=projected,
                        gain=gain, rank=rank)


def adjoint_sequence(F, seed, count):
    """
    Rows ``g_k = (F^T)^{count-1-k} seed`` for ``k = 0 .. count-1``, in O(count n^2).

    Blocked so the work is matrix products: powers ``(F^T)^j`` for ``j < L``
    (``L ~ sqrt(count)``) applied to block seeds ``(F^T)^{bL} seed``.

    Returns
    -------
    ndarray, shape (count, n)

    """
    F = np.asarray(F, dtype=float)
    seed = np.asarray(seed, dtype=float)
    n = seed.size
    block = max(1, int(math.isqrt(count)))
    powers = np.empty((block, n, n))
    powers[0] = np.eye(n)
    for j in range(1, block):
        powers[j] = F.T @ powers[j - 1]
    jump = F.T @ powers[block - 1]
    blocks = -(-count // block)
    seeds = np.empty((blocks, n))
    seeds[0] = seed
    for b in range(1, blocks):
        seeds[b] = jump @ seeds[b - 1]
    # rows[b * block + j] = powers[j] @ seeds[b] = (F^T)^(b*block + j) seed
    rows = np.einsum('jxy,by->bjx', powers, seeds, optimize=True)
    rows = rows.reshape(blocks * block, n)[:count]
    return rows[::-1].copy()


@dataclass(frozen=True)
class ContinuousControl:
    """
    The continuous matched filter ``u*(s) = beta K e^{A^T (T - s)} w``.

    Attributes
    ----------
    beta : float
        Gain fixing the terminal mean shift.
    energy : float
        ``1/2 int u^T W u dt = beta^2 (w^T W_c w) / 2``.
    shift : float
        Terminal mean shift ``beta w^T W_c w``.

    """

    A: np.ndarray
    gain: np.ndarray
    w: np.ndarray
    horizon: float
    beta: float
    energy: float
    shift: float

    def at(self, times):
        """
        Evaluate ``u*(t)``; ``times`` in [0, T] (any order, any spacing).

        Returns
        -------
        ndarray, shape (len(times), m)

        """
        times = np.atleast_1d(numbers('times', times)).astype(float)
        if times.ndim != 1:
            raise ModelError('times', f'expected a flat list of times, got shape {times.shape}')
        if times.size == 0:
            return np.zeros((0, self.gain.shape[0]))
        inside = np.isfinite(times).all() and times.min() >= 0 and (
            times.max() <= self.horizon * (1 + 1e-12))
        if not inside:
            raise ModelError('times', f'must lie in [0, {self.horizon}]')
        spacing = np.diff(times)
        uniform = spacing.size > 1 and spacing[0] > 0 and np.allclose(
            spacing, spacing[0], rtol=1e-12, atol=0)
        if uniform:
            # Uniform grid: one exponential, then the O(K n^2) adjoint recursion.
            last = scipy.linalg.expm(self.A.T * (self.horizon - times[-1])) @ self.w
            step = scipy.linalg.expm(self.A * spacing[0])
            costates = adjoint_sequence(step, last, times.size)
        else:
            costates = np.stack([scipy.linalg.expm(self.A.T * (self.horizon - t)) @ self.w
                                 for t in times])
        return self.beta * costates @ self.gain.T


_SPLITTER = 134217729.0  # 2^27 + 1


def _split(values):
    """Return Veltkamp's split ``x = hi + lo`` with 26-bit halves (exact)."""
    scaled = _SPLITTER * values
    high = scaled - (scaled - values)
    return high, values - high


def _two_product(a, b):
    """Return ``(p, e)`` with ``p + e = a b`` exactly (Dekker's product)."""
    product = a * b
    a_high, a_low = _split(a)
    b_high, b_low = _split(b)
    error = ((a_high * b_high - product) + a_high * b_low + a_low * b_high) + a_low * b_low
    return product, error


def _exact_sum(parts):
    """Return ``(hi, lo)`` with ``hi + lo`` the sum of the float arrays to about eps^2."""
    values = [float(x) for part in parts for x in np.ravel(part)]
    high = math.fsum(values)
    return high, math.fsum(values + [-high])


def quadratic_sum(u, weight):
    """
    Return ``sum_k u_k^T W u_k`` of the rows of u for an exactly given W, as ``(hi, lo)``.

    The Gram matrix ``u^T u`` and the products with W are formed with error-free
    products (Dekker) and exact sums (``math.fsum``), so the result is right to
    about eps however W is conditioned; a plain dot product loses ``eps cond(W)``.
    """
    m = u.shape[1]
    parts = []
    for i in range(m):
        for j in range(i, m):
            high, low = _exact_sum(_two_product(u[:, i], u[:, j]))
            factor = weight[i, j] if i == j else weight[i, j] + weight[j, i]
            product, error = _two_product(np.array(factor), np.array(high))
            parts.extend([product, error, factor * low])
    return _exact_sum(parts)


def zoh_sequence(A_d, B_d, gain, weight_root, w, shift, w_gram_w, steps, weight=None,
                 weight_scale=1.0):
    """
    Return the optimal sequence ``U_k = lambda gain g_k`` reaching a terminal mean shift.

    Parameters
    ----------
    A_d, B_d : ndarray
        The ZOH chain.
    gain : ndarray, shape (m, n)
        ``M^+ B_d^T / dt`` (zoh metric) or ``M_d^+ B_d^T`` (discrete metric).
    weight_root : ndarray, shape (k, m)
        ``G`` with per-step energy weight ``G^T G``: ``dt M`` (zoh) or ``M_d`` (discrete).
    w : ndarray, shape (n,)
        Event normal.
    shift : float
        Required terminal mean shift delta.
    w_gram_w : float
        ``w^T W w`` of the metric's Gramian (> 0).
    steps : int
        Number of samples N.
    weight : ndarray, shape (m, m), optional
        The per-step weight given exactly (``R``, scaled by ``weight_scale``): the
        energy is then summed with :func:`quadratic_sum` instead of from weight_root.
    weight_scale : float
        Factor of ``weight`` (dt).

    Returns
    -------
    u : ndarray, shape (steps, m)
    energy : float
        ``1/2 sum_k U_k^T (G^T G) U_k``, summed from u (accurate however the weight
        is conditioned).
    realized_shift : float
        ``sum_k g_k^T B_d U_k``, summed from u.

    """
    scale = shift / w_gram_w
    u = np.empty((steps, gain.shape[0]))
    energies, exact = [], []
    realized = 0.0
    seed = np.asarray(w, dtype=float)
    # Chunks from the end backwards keep memory bounded; each seeds the one before it.
    for stop in range(steps, 0, -_CHUNK_ROWS):
        start = max(0, stop - _CHUNK_ROWS)
        costates = adjoint_sequence(A_d, seed, stop - start)
        chunk = scale * (costates @ gain.T)
        u[start:stop] = chunk
        if weight is None:
            weighted = chunk @ weight_root.T
            energies.append(float(np.einsum('ki,ki->', weighted, weighted)))
        else:
            exact.extend(quadratic_sum(chunk, weight))
        realized += float(np.einsum('ki,ij,kj->', costates, B_d, chunk, optimize=True))
        seed = A_d.T @ costates[0]
    energy = math.fsum(energies) if weight is None else weight_scale * math.fsum(exact)
    return u, 0.5 * energy, realized
