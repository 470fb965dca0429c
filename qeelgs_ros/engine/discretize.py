"""
Exact zero-order-hold discretization by block exponentials.

For a sample time dt the sampled chain is ``X_{k+1} = A_d X_k + B_d U_k + xi_k``
with ``xi_k ~ N(0, Sigma_d)``, where

    expm([[A, B], [0, 0]] dt) = [[A_d, B_d], [0, I]],
    Sigma_d = int_0^dt e^{A s} Sigma e^{A^T s} ds.

No inverse of A is formed, so singular and stiff A are fine.
"""

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from .gramians import gramian

__all__ = ['Discretization', 'discretize_zoh']


@dataclass(frozen=True)
class Discretization:
    """The exact ZOH chain: ``A_d`` (n x n), ``B_d`` (n x m), ``Sigma_d`` (n x n), dt [s]."""

    A_d: np.ndarray
    B_d: np.ndarray
    Sigma_d: np.ndarray
    sample_time: float


def discretize_zoh(A, B, Sigma, sample_time):
    """
    Exact ZOH discretization ``(A_d, B_d, Sigma_d)`` of ``dX = A X dt + B u dt + Sigma^1/2 dW``.

    Parameters
    ----------
    A, B, Sigma : ndarray, shapes (n, n), (n, m), (n, n)
        The plant's drift [1/s], input matrix and diffusion covariance rate.
    sample_time : float
        dt > 0 [s].

    Returns
    -------
    Discretization

    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    n, m = B.shape
    # B_d is linear in B: exponentiate with B / scale, so that a large B does not force
    # squarings that wash out A_d.
    scale = float(np.abs(B).max()) if B.size else 0.0
    scale = scale if scale > 0.0 else 1.0
    block = np.zeros((n + m, n + m))
    block[:n, :n] = A * sample_time
    block[:n, n:] = (B / scale) * sample_time
    exp_block = scipy.linalg.expm(block)
    return Discretization(A_d=exp_block[:n, :n], B_d=exp_block[:n, n:] * scale,
                          Sigma_d=gramian(A, Sigma, sample_time), sample_time=sample_time)
