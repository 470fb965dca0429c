"""
The paper's way of computing the Gramians, re-implemented for comparison only.

Nothing in the package uses this module.  It follows the description of the
paper's reference script (ERRATA item 7):

* continuous Gramians, one block exponential per Gramian, then a solve:
  ``expm([[A, Q], [0, -A^T]] T) = [[F11, F12], [0, F22]]`` with
  ``F22 = e^{-A^T T}`` and ``F12 = int_0^T e^{A (T - s)} Q e^{-A^T s} ds``, so
  ``G = F12 (e^{-A^T T})^{-1}``, formed with ``solve`` against ``F22``.  For stiff
  or unstable A the matrix ``e^{-A^T T}`` overflows or is so ill conditioned
  that the solve loses every digit;
* discrete Gramians by the O(N) recursion ``S_{k+1} = Q + F S_k F^T``.
"""

import numpy as np
import scipy.linalg


def van_loan_block(A, Q, horizon):
    """Return the 2n x 2n block ``[[A, Q], [0, -A^T]] T`` that the paper's script exponentiates."""
    A = np.asarray(A, dtype=float)
    n = A.shape[0]
    block = np.zeros((2 * n, 2 * n))
    block[:n, :n] = A * horizon
    block[:n, n:] = np.asarray(Q, dtype=float) * horizon
    block[n:, n:] = -A.T * horizon
    return block


def paper_gramian(A, Q, horizon):
    """``int_0^T e^{A s} Q e^{A^T s} ds`` as ``F12 (e^{-A^T T})^{-1}`` (one expm, one solve)."""
    n = np.asarray(A).shape[0]
    with np.errstate(all='ignore'):
        exp_block = scipy.linalg.expm(van_loan_block(A, Q, horizon))
        f12 = exp_block[:n, n:]
        f22 = exp_block[n:, n:]
        if not np.isfinite(f22).all():
            return np.full((n, n), np.nan if np.isnan(f22).any() else np.inf)
        # G F22 = F12  <=>  F22^T G^T = F12^T.
        try:
            return np.linalg.solve(f22.T, f12.T).T
        except np.linalg.LinAlgError:
            return np.full((n, n), np.nan)


def paper_gramians(A, Qs, horizon):
    """One :func:`paper_gramian` per weight (the script takes one exponential per Gramian)."""
    return [paper_gramian(A, Q, horizon) for Q in Qs]


def recursion_discrete_gramians(F, Qs, steps):
    """
    ``S_i = sum_{j<N} F^j Q_i (F^j)^T`` by the O(N) recursion ``S <- Q + F S F^T``.

    All weights are carried in one stacked array through a single Python loop,
    which is faster than one loop per Gramian (so ratios against it are on the
    safe side).
    """
    F = np.asarray(F, dtype=float)
    weights = np.stack([np.asarray(q, dtype=float) for q in Qs])
    total = weights.copy()
    transposed = F.T
    for _ in range(int(steps) - 1):
        total = weights + F @ total @ transposed
    return list(total)
