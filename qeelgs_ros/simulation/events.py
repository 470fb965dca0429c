"""
Statistics of the terminal state ``X_T``: projections and event indicators.

Each function returns a callable ``f(terminal)`` for terminal states of shape
(P, n): a number per path for :func:`projection`, a boolean per path for the
events (estimated as a proportion by the simulator).
"""

import numpy as np
import scipy.linalg

__all__ = ['ellipsoid', 'halfspace', 'interval', 'projection']


def projection(w):
    """``X_T -> w^T X_T`` for terminal states of shape (P, n)."""
    w = np.asarray(w, dtype=float)
    return lambda terminal: terminal @ w


def halfspace(w, threshold):
    """Return the indicator of the halfspace event ``{w^T X_T >= threshold}``."""
    w = np.asarray(w, dtype=float)
    return lambda terminal: terminal @ w >= threshold


def interval(w, lower, upper, complement=False):
    """Return the indicator of ``{lower <= w^T X_T <= upper}`` (or of its complement)."""
    w = np.asarray(w, dtype=float)

    def indicator(terminal):
        value = terminal @ w
        inside = (value >= lower) & (value <= upper)
        return ~inside if complement else inside
    return indicator


def ellipsoid(center, factor, radius, complement=False):
    """
    Return the indicator of ``{|F^-1 (X_T - c)| <= r}`` (or of its complement).

    Parameters
    ----------
    center : array_like, shape (n,)
        c, in state units.
    factor : array_like, shape (n, n)
        Lower-triangular F; with ``F F^T = V_T`` the event is a ball in the
        whitened coordinates of the terminal law.
    radius : float
        r, in whitened units.
    complement : bool
        Indicate the outside of the ellipsoid instead.

    """
    center = np.asarray(center, dtype=float)
    factor = np.asarray(factor, dtype=float)

    def indicator(terminal):
        whitened = scipy.linalg.solve_triangular(factor, (terminal - center).T, lower=True)
        inside = np.einsum('ij,ij->j', whitened, whitened) <= radius * radius
        return ~inside if complement else inside
    return indicator
