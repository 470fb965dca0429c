"""
Exact zero-order-hold discretization by block exponentials.

For a sample time dt the sampled chain is ``X_{k+1} = A_d X_k + B_d U_k + xi_k``
with ``xi_k ~ N(0, Sigma_d)``, where

    expm([[A, I], [0, 0]] dt) = [[A_d, Gamma], [0, I]],   B_d = Gamma B,
    Sigma_d = int_0^dt e^{A s} Sigma e^{A^T s} ds.

No inverse of A is formed, so singular and stiff A are fine.
"""

from dataclasses import dataclass
import math

import numpy as np
import scipy.linalg

from .factors import Factor, psd_factor
from .gramians import gramian_factors

_EPS = float(np.finfo(float).eps)

__all__ = ['Discretization', 'discretize_zoh']


@dataclass(frozen=True)
class Discretization:
    """
    The exact ZOH chain for one sample time dt [s].

    Attributes
    ----------
    A_d : ndarray, shape (n, n)
    B_d : ndarray, shape (n, m)
    B_d_error : float
        Bound of the rounding error of each row of ``B_d = Gamma B`` (from the
        block exponential: ``eps dt ||B|| max(1, ||A_d||)``).  Where ``B_d`` is
        itself that small, e.g. an oscillator sampled at its period, the sampled
        metrics are not resolved.
    input_map : ndarray, shape (n, n)
        ``Gamma = int_0^dt e^{As} ds``; ``B_d = Gamma B``.
    input_map_error : float
        Bound of the error of each row of Gamma.
    Sigma_d_factor : Factor
        Factor of ``Sigma_d`` with its row errors.
    sample_time : float

    """

    A_d: np.ndarray
    B_d: np.ndarray
    B_d_error: float
    input_map: np.ndarray
    input_map_error: float
    Sigma_d_factor: Factor
    sample_time: float

    @property
    def Sigma_d(self):
        """``Sigma_d = int_0^dt e^{As} Sigma e^{A^T s} ds``, shape (n, n)."""
        return self.Sigma_d_factor.matrix


def discretize_zoh(A, B, Sigma, sample_time, sigma_root=None):
    """
    Exact ZOH discretization ``(A_d, B_d, Sigma_d)`` of ``dX = A X dt + B u dt + Sigma^1/2 dW``.

    Parameters
    ----------
    A, B, Sigma : ndarray, shapes (n, n), (n, m), (n, n)
        The plant's drift [1/s], input matrix and diffusion covariance rate.
    sample_time : float
        dt > 0 [s].
    sigma_root : Factor, optional
        Factor of Sigma (by default its Cholesky factor).

    Returns
    -------
    Discretization

    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    n, m = B.shape
    # Gamma = int_0^dt e^{As} ds is linear in the identity block: exponentiate it scaled to
    # at most 1, so that a long dt does not force squarings that wash out A_d.
    unit = min(sample_time, 1.0)
    block = np.zeros((2 * n, 2 * n))
    block[:n, :n] = A * sample_time
    block[:n, n:] = np.eye(n) * unit
    exp_block = scipy.linalg.expm(block)
    A_d = exp_block[:n, :n]
    input_map = exp_block[:n, n:] * (sample_time / unit)
    if sigma_root is None:
        sigma_root = psd_factor(Sigma)
    _, (sigma_d,) = gramian_factors(A, [sigma_root], sample_time)
    with np.errstate(over='ignore', invalid='ignore'):
        spread = float(np.linalg.norm(A_d, 2)) if np.isfinite(A_d).all() else math.inf
        map_error = 2 * n * _EPS * sample_time * max(1.0, spread)
        B_d = input_map @ B
    return Discretization(A_d=A_d, B_d=B_d, B_d_error=map_error * float(np.linalg.norm(B, 2)),
                          input_map=input_map, input_map_error=map_error,
                          Sigma_d_factor=sigma_d, sample_time=sample_time)
