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

from .errors import ModelError
from .inputs import numbers

__all__ = ['adjoint_sequence', 'ContinuousControl', 'effort_factor', 'EffortFactor',
           'M_RANK_RTOL', 'zoh_sequence']

#: Relative eigenvalue tolerance of M (so ``sqrt`` of it on the singular values of
#: ``Sigma^{-1/2} B``) below which a direction of the input counts as free of effect.
M_RANK_RTOL = 1e-12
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
    pinv : ndarray, shape (m, m)
        ``W^+`` (rank-truncated at :data:`M_RANK_RTOL`).
    gram_weight : ndarray, shape (n, n)
        ``B W^+ B^T``, symmetric PSD: the Q of the controllability Gramian.
    gain : ndarray, shape (m, n)
        ``W^+ B^T``.
    rank : int
        Numerical rank of W.

    """

    weight: np.ndarray
    pinv: np.ndarray
    gram_weight: np.ndarray
    gain: np.ndarray
    rank: int


def effort_factor(B, Sigma, R=None, field='system.Sigma'):
    """
    Build the :class:`EffortFactor` of ``M = B^T Sigma^-1 B`` (or of an SPD ``R``).

    With ``Sigma = L L^T`` and ``L^-1 B = U S V^T`` (rank r), ``M^+ = V S^-2 V^T``
    and ``B M^+ B^T = (L U_r)(L U_r)^T``: PSD by construction, no inverse of M.
    """
    B = np.asarray(B, dtype=float)
    if R is not None:
        chol_r = scipy.linalg.cho_factor(R, lower=True)
        gain = scipy.linalg.cho_solve(chol_r, B.T)
        half = scipy.linalg.solve_triangular(chol_r[0], B.T, lower=True).T
        pinv = scipy.linalg.cho_solve(chol_r, np.eye(R.shape[0]))
        return EffortFactor(weight=np.array(R), pinv=0.5 * (pinv + pinv.T),
                            gram_weight=half @ half.T, gain=gain, rank=R.shape[0])
    try:
        lower = np.linalg.cholesky(Sigma)
    except np.linalg.LinAlgError:
        raise ModelError(
            field, 'is numerically singular (Cholesky factorization failed)') from None
    whitened = scipy.linalg.solve_triangular(lower, B, lower=True)
    try:
        if not np.isfinite(whitened).all():
            raise np.linalg.LinAlgError
        left, singular, right_t = np.linalg.svd(whitened, full_matrices=False)
    except np.linalg.LinAlgError:
        raise ModelError('system.B', 'Sigma^{-1/2} B exceeds the floating-point range '
                         '(B is too large for the noise level Sigma)') from None
    cutoff = math.sqrt(M_RANK_RTOL) * (singular[0] if singular.size else 0.0)
    rank = int(np.count_nonzero(singular > cutoff)) if singular.size and singular[0] > 0 else 0
    with np.errstate(over='ignore', divide='ignore'):
        representable = rank == 0 or (
            math.isfinite(singular[0] ** 2) and math.isfinite(singular[rank - 1] ** -2.0))
    if not representable:
        raise ModelError('system.B', 'the effort weight B^T Sigma^-1 B is outside the '
                         f'floating-point range (singular values of Sigma^-1/2 B from '
                         f'{singular[rank - 1]:.3g} to {singular[0]:.3g}); rescale the input')
    right = right_t[:rank].T
    pinv = (right / singular[:rank] ** 2) @ right.T
    half = lower @ left[:, :rank]
    weight = whitened.T @ whitened
    return EffortFactor(weight=0.5 * (weight + weight.T), pinv=pinv, gram_weight=half @ half.T,
                        gain=pinv @ B.T, rank=rank)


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


def zoh_sequence(A_d, B_d, gain, weight, w, shift, w_gram_w, steps):
    """
    Return the optimal sequence ``U_k = lambda gain g_k`` reaching a terminal mean shift.

    Parameters
    ----------
    A_d, B_d : ndarray
        The ZOH chain.
    gain : ndarray, shape (m, n)
        ``M^+ B_d^T / dt`` (zoh metric) or ``M_d^+ B_d^T`` (discrete metric).
    weight : ndarray, shape (m, m)
        Per-step energy weight: ``dt M`` (zoh) or ``M_d`` (discrete).
    w : ndarray, shape (n,)
        Event normal.
    shift : float
        Required terminal mean shift delta.
    w_gram_w : float
        ``w^T W w`` of the metric's Gramian (> 0).
    steps : int
        Number of samples N.

    Returns
    -------
    u : ndarray, shape (steps, m)
    energy : float
        ``1/2 sum_k U_k^T weight U_k``, summed from u.
    realized_shift : float
        ``sum_k g_k^T B_d U_k``, summed from u.

    """
    scale = shift / w_gram_w
    u = np.empty((steps, gain.shape[0]))
    energy = 0.0
    realized = 0.0
    seed = np.asarray(w, dtype=float)
    # Chunks from the end backwards keep memory bounded; each seeds the one before it.
    for stop in range(steps, 0, -_CHUNK_ROWS):
        start = max(0, stop - _CHUNK_ROWS)
        costates = adjoint_sequence(A_d, seed, stop - start)
        chunk = scale * (costates @ gain.T)
        u[start:stop] = chunk
        energy += 0.5 * float(np.einsum('ki,ij,kj->', chunk, weight, chunk, optimize=True))
        realized += float(np.einsum('ki,ij,kj->', costates, B_d, chunk, optimize=True))
        seed = A_d.T @ costates[0]
    return u, energy, realized
