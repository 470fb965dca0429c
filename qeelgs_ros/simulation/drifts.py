"""
Deterministic parts of the sampled chain: per-step increments and what they imply.

The chain is ``X_{k+1} = A_d X_k + d_k + xi_k`` with ``xi_k ~ N(0, Sigma_d)``.
The increment ``d_k`` is ``B_d U_k`` for a zero-order-hold input
(:func:`zoh_drift`) or the exact response of one step to a continuous input
(:func:`continuous_drift`).  Girsanov for the chain: the mean over paths of the
log-likelihood ratio against the chain without increments is the chain's KL
divergence ``1/2 sum_k d_k^T Sigma_d^-1 d_k`` (:func:`chain_kl`).
"""

import numpy as np
import scipy.linalg

__all__ = ['chain_kl', 'continuous_drift', 'initial_factor', 'mean_shift', 'noise_root',
           'whitened_drift', 'zoh_drift']


def zoh_drift(B_d, inputs):
    """
    Return the per-step increments ``d_k = B_d U_k`` of a zero-order-hold sequence.

    Parameters
    ----------
    B_d : ndarray, shape (n, m)
        ZOH input matrix.
    inputs : ndarray, shape (N, m)
        ``U_k``, row k held on ``[k dt, (k + 1) dt)``.

    Returns
    -------
    ndarray, shape (N, n)

    """
    return np.asarray(inputs, dtype=float) @ np.asarray(B_d, dtype=float).T


def continuous_drift(input_at, A, B, transition, horizon, steps):
    """
    Per-step response ``d_k = int_0^h e^{A (h - s)} B u(t_k + s) ds`` to a continuous input.

    Simpson's rule on each step ``[t_k, t_k + h]``, ``h = T / N``:
    ``d_k ~ h/6 (e^{A h} B u(t_k) + 4 e^{A h/2} B u(t_k + h/2) + B u(t_k + h))``;
    the error is O(h^4) per unit time for a smooth u.

    Parameters
    ----------
    input_at : callable
        ``input_at(times)`` returns u at the times, shape (len(times), m).
    A : ndarray, shape (n, n)
        Drift matrix [1/s].
    B : ndarray, shape (n, m)
        Input matrix.
    transition : ndarray, shape (n, n)
        ``e^{A h}`` (the fine chain's ``A_d``).
    horizon : float
        T [s].
    steps : int
        N.

    Returns
    -------
    ndarray, shape (N, n)

    """
    h = horizon / steps
    times = np.linspace(0.0, horizon, 2 * steps + 1)
    forced = np.asarray(input_at(times), dtype=float) @ np.asarray(B, dtype=float).T
    half = scipy.linalg.expm(np.asarray(A, dtype=float) * (0.5 * h))
    return (h / 6.0) * (forced[0:-1:2] @ transition.T + 4.0 * (forced[1::2] @ half.T)
                        + forced[2::2])


def mean_shift(transition, drift):
    """
    Terminal mean displacement ``sum_k A_d^{N-1-k} d_k`` by the forward recursion.

    Returns
    -------
    ndarray, shape (n,)

    """
    mean = np.zeros(np.asarray(transition).shape[0])
    for increment in np.asarray(drift, dtype=float):
        mean = transition @ mean + increment
    return mean


def noise_root(noise_cov):
    """
    Return L, shape (n, n), with ``L L^T = Sigma_d``.

    The lower Cholesky factor, or for a singular (positive semidefinite) Sigma_d the
    eigenvector factor (eigenvalues clipped at 0).
    """
    noise_cov = np.asarray(noise_cov, dtype=float)
    try:
        return np.linalg.cholesky(noise_cov)
    except np.linalg.LinAlgError:
        values, vectors = np.linalg.eigh(0.5 * (noise_cov + noise_cov.T))
        return vectors * np.sqrt(np.clip(values, 0.0, None))


def whitened_drift(noise_cov, drift):
    """
    Return the rows ``L^-1 d_k`` with ``Sigma_d = L L^T`` (lower Cholesky factor).

    ``L^+ d_k`` for a singular Sigma_d, whose drifts the engine keeps inside its range.

    Returns
    -------
    ndarray, shape (N, n)

    """
    drift = np.asarray(drift, dtype=float)
    noise_cov = np.asarray(noise_cov, dtype=float)
    try:
        lower = np.linalg.cholesky(noise_cov)
    except np.linalg.LinAlgError:
        return np.linalg.lstsq(noise_root(noise_cov), drift.T, rcond=None)[0].T
    return scipy.linalg.solve_triangular(lower, drift.T, lower=True).T


def chain_kl(noise_cov, drift):
    """
    KL divergence of the chain with increments d_k from the one without.

    ``D_KL = 1/2 sum_k d_k^T Sigma_d^-1 d_k`` (dimensionless).
    """
    white = whitened_drift(noise_cov, drift)
    return 0.5 * float(np.einsum('ki,ki->', white, white))


def initial_factor(P0, n):
    """Return F with ``F F^T = P0`` for a PSD P0 (eigenvalues clipped at 0), or None."""
    if P0 is None:
        return None
    values, vectors = np.linalg.eigh(np.asarray(P0, dtype=float).reshape(n, n))
    return vectors * np.sqrt(np.clip(values, 0.0, None))
