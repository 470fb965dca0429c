"""
Continuous and discrete Gramians without inverses, by doubling on the horizon.

Continuous:  ``G(T) = int_0^T e^{A s} Q e^{A^T s} ds`` for one or several PSD ``Q``.
Discrete:    ``S(N) = sum_{j=0}^{N-1} F^j Q (F^j)^T``.

Both obey a doubling law that only adds positive semidefinite terms,

    G(2t) = G(t) + e^{A t} G(t) e^{A^T t},      S(a + b) = S(a) + F^a S(b) (F^a)^T,

so they stay accurate where ``e^{-A T}`` overflows (stiff or unstable A).  The
continuous Gramian on a short base interval tau, with ``||A|| tau <= 1/2``, is
the inverse-free Van Loan form: with ``H = [[-A, Q], [0, A^T]] tau``,
``expm(H) = [[F11, F12], [0, F22]]`` and ``G(tau) = F22^T F12``.
"""

import math

import numpy as np
import scipy.linalg

from .threads import blas_threads_for

__all__ = ['BASE_NORM', 'discrete_gramian', 'discrete_gramians', 'doublings', 'gramian',
           'gramians']

#: Largest ``||A||_1 * tau`` on the Van Loan base interval before doubling.
BASE_NORM = 0.5


def _symmetrize(matrix):
    return 0.5 * (matrix + matrix.swapaxes(-1, -2))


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


def _van_loan(A, Q, tau):
    """Return ``(e^{A tau}, int_0^tau e^{A s} Q e^{A^T s} ds)`` for a short tau."""
    n = A.shape[0]
    scale = float(np.abs(Q).max())
    if scale == 0.0:
        return scipy.linalg.expm(A * tau), np.zeros_like(Q)
    # F12 is linear in Q: the block holds Q * tau / unit, with the norm of that part fixed
    # at BASE_NORM, so that A alone sets the block's norm (and Pade order).
    unit = tau * scale * n / BASE_NORM
    block = np.zeros((2 * n, 2 * n))
    block[:n, :n] = -A * tau
    block[:n, n:] = Q * (BASE_NORM / (scale * n))
    block[n:, n:] = A.T * tau
    exp_block = scipy.linalg.expm(block)
    transition = exp_block[n:, n:].T
    return transition, _symmetrize(transition @ exp_block[:n, n:]) * unit


def gramians(A, Qs, horizon):
    """
    Continuous Gramians of several weights on ``[0, horizon]``.

    Computes ``G_i = int_0^T e^{A s} Q_i e^{A^T s} ds`` by one Van Loan block
    exponential per weight on a base interval ``tau = T / 2^k`` followed by
    ``k`` doublings shared by all weights; cost ``O((k + 1) n^3)``.

    Parameters
    ----------
    A : ndarray, shape (n, n)
        Drift matrix [1/s].
    Qs : sequence of ndarray, shape (n, n)
        Symmetric PSD weights (e.g. Sigma and ``B M^+ B^T``).
    horizon : float
        T > 0 [s].

    Returns
    -------
    transition : ndarray, shape (n, n)
        ``e^{A T}``.
    grams : list of ndarray, shape (n, n)
        The Gramians, symmetric PSD.

    """
    A = np.asarray(A, dtype=float)
    with blas_threads_for(A.shape[0]):
        return _gramians(A, Qs, horizon)


def _gramians(A, Qs, horizon):
    tau, doublings = _base_interval(A, horizon)
    transition = None
    grams = []
    for Q in Qs:
        transition, gram = _van_loan(A, np.asarray(Q, dtype=float), tau)
        grams.append(gram)
    if transition is None:
        transition = scipy.linalg.expm(A * tau)
    if not grams:
        for _ in range(doublings):
            transition = transition @ transition
        return transition, []
    stack = np.stack(grams)
    for _ in range(doublings):
        stack = _symmetrize(stack + transition @ stack @ transition.T)
        transition = transition @ transition
    return transition, list(stack)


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
    Discrete Gramians ``S_i = sum_{j<N} F^j Q_i (F^j)^T`` by binary doubling.

    Walks the bits of N from the most significant: doubling
    ``S(2k) = S(k) + F^k S(k) F^{kT}`` and increment ``S(k+1) = Q + F S(k) F^T``;
    cost ``O(n^3 log N)`` instead of the ``O(N n^3)`` recursion.

    Parameters
    ----------
    F : ndarray, shape (n, n)
        One-step transition (``A_d``).
    Qs : sequence of ndarray, shape (n, n)
        Symmetric PSD weights (e.g. Sigma_d).
    steps : int
        N >= 1.

    Returns
    -------
    power : ndarray, shape (n, n)
        ``F^N``.
    grams : list of ndarray, shape (n, n)

    """
    F = np.asarray(F, dtype=float)
    if steps < 1:
        raise ValueError('steps must be >= 1')
    with blas_threads_for(F.shape[0]):
        return _discrete_gramians(F, Qs, steps)


def _discrete_gramians(F, Qs, steps):
    Q = np.stack([np.asarray(q, dtype=float) for q in Qs])
    stack = Q.copy()
    power = F.copy()
    for bit in bin(int(steps))[3:]:
        stack = _symmetrize(stack + power @ stack @ power.T)
        power = power @ power
        if bit == '1':
            stack = _symmetrize(Q + F @ stack @ F.T)
            power = F @ power
    return power, list(stack)


def discrete_gramian(F, Q, steps):
    """Discrete Gramian ``sum_{j<N} F^j Q (F^j)^T``; see :func:`discrete_gramians`."""
    return discrete_gramians(F, [Q], steps)[1][0]
