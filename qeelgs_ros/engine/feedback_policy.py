"""
A sampled closed-loop policy: the table of the dynamic program, applied to states.

:func:`.feedback_dp.solve` tabulates ``alpha_k(z)`` on its grid; the policy maps a
state estimate ``x`` at step k to the command ``U_k = alpha_k(y_k) gain g_k``
(``y_k = c_k^T x``), gives the success probability ``P(y_N >= a | y_k)`` under
itself, clips commands to a box of per-input limits, and evaluates itself
exactly on the chain.

Clipping keeps the reduction: the command of step k lies along the fixed
direction ``d_k = gain g_k``, so the box ``|U_i| <= c_i`` is the interval
``|alpha| <= a_k = min_i c_i / |d_{k,i}|`` of the multiplier, and the clipped
policy is again a function of ``y_k`` alone (``alpha`` saturated at ``+-a_k``),
whose shift ``g_k^T B_d U_k`` and energy the chain evaluates exactly.
"""

from dataclasses import dataclass, replace
import functools
from typing import Optional, Union

import numpy as np

from .errors import ModelError
from .feedback_dp import at_start, evaluate, StatisticChain
from .feedback_grid import Grid

__all__ = ['command_limits', 'FeedbackPolicy']


def command_limits(max_command, input_dim):
    """
    Check ``max_command``: one limit for every input, or one per input.

    Parameters
    ----------
    max_command : float, sequence of float, or None
        Limits ``|U_i| <= c_i`` (> 0, finite); a number applies to every input.
    input_dim : int
        m.

    Returns
    -------
    float, tuple of float, or None
        The limit as given (a sequence as a tuple).

    Raises
    ------
    ModelError
        ``max_command``: not numbers, the wrong length, or not finite and > 0.

    """
    if max_command is None:
        return None
    if isinstance(max_command, (bool, np.bool_, str, bytes)):
        raise ModelError('max_command', f'expected numbers, got {max_command!r:.40}')
    try:
        limits = np.asarray(max_command, dtype=float)
    except (TypeError, ValueError):
        raise ModelError('max_command', f'expected numbers, got {max_command!r:.40}') from None
    if limits.ndim > 1 or (limits.ndim == 1 and limits.size != input_dim):
        raise ModelError('max_command', f'expected one number or {input_dim} (one per input), '
                         f'got {limits.size}')
    if not (np.isfinite(limits).all() and (limits > 0.0).all()):
        raise ModelError('max_command', f'must be finite and > 0, got {limits.tolist()}')
    return float(limits) if limits.ndim == 0 else tuple(float(c) for c in limits)


@dataclass(frozen=True, eq=False)
class FeedbackPolicy:
    """
    A sampled closed-loop policy: ``U_k = alpha_k(y_k) gain g_k`` with ``y_k = c_k^T x``.

    ``alpha`` is tabulated on a uniform grid of ``z = sign (y - offset) / scale``
    and interpolated linearly; with ``max_command`` the multiplier saturates at
    ``+-a_k`` so that the command stays in the box ``|U_i| <= c_i`` along its
    direction (the limiting entry exactly at its limit).

    Attributes
    ----------
    mode : str
        'zoh' or 'discrete' (the metric whose cost it minimizes).
    sample_time : float
        dt [s].
    grid : Grid
    alpha : ndarray, shape (N, size)
        Normalized multipliers (``alpha_phys = sign alpha / scale``).
    event_probability, event_complement : ndarray, shape (N, size)
        ``P(w^T x_N >= a | z at step k)`` under the (unclipped) policy, and 1 minus it.
    statistic : ndarray, shape (N, n)
        Rows ``c_k``.
    directions : ndarray, shape (N, m)
        Rows ``gain g_k`` (the command per unit alpha).
    rates : ndarray, shape (N, m)
        Rows ``B_d^T g_k`` (the shift of y per unit command).
    weight : ndarray, shape (m, m)
        Per-step energy weight (``dt M`` or ``M_d``).
    offset, scale, sign : float
        ``z = sign (y - offset) / scale``.
    max_command : float, tuple of float, or None
        Limits of the inputs (a number: the same for all), as given.

    """

    mode: str
    sample_time: float
    grid: Grid
    alpha: np.ndarray
    event_probability: np.ndarray
    event_complement: np.ndarray
    statistic: np.ndarray
    directions: np.ndarray
    rates: np.ndarray
    weight: np.ndarray
    chain: StatisticChain
    offset: float
    scale: float
    sign: float
    max_command: Optional[Union[float, tuple]] = None

    @property
    def steps(self):
        """Return N."""
        return self.alpha.shape[0]

    def with_max_command(self, max_command):
        """Return the same policy with its commands limited to ``max_command`` (None: off)."""
        return replace(self, max_command=command_limits(max_command, self.directions.shape[1]))

    @functools.cached_property
    def limits(self):
        """Return ``c``, shape (m,), or None."""
        if self.max_command is None:
            return None
        return np.broadcast_to(np.asarray(self.max_command, dtype=float),
                               (self.directions.shape[1],)).copy()

    @functools.cached_property
    def alpha_limits(self):
        """
        Return ``a_k = min_i c_i / |d_{k,i}|`` and the limiting input of every step.

        Returns
        -------
        bound : ndarray, shape (N,)
            Largest physical ``|alpha|`` whose command lies in the box (inf: d_k = 0).
        binding : ndarray of int, shape (N,)
            The input i that reaches its limit first.

        """
        with np.errstate(divide='ignore'):
            ratios = self.limits / np.abs(self.directions)
        binding = np.argmin(ratios, axis=1)
        return ratios[np.arange(self.steps), binding], binding

    def _limited(self, k, alpha):
        """Commands of physical multipliers ``alpha`` (shape (P,)) at step k, in the box."""
        bound, binding = self.alpha_limits
        saturated = np.abs(alpha) > bound[k]
        u = np.clip(alpha, -bound[k], bound[k])[:, np.newaxis] * self.directions[k]
        limits = self.limits
        u = np.clip(u, -limits, limits)
        j = binding[k]
        # The limiting input exactly at its limit (the product above may miss it by an ulp).
        u[saturated, j] = np.copysign(limits[j], alpha[saturated] * self.directions[k, j])
        return u

    def normalized(self, k, y):
        """``z = sign (y - offset) / scale`` of a statistic value (or array)."""
        return self.sign * (y - self.offset) / self.scale

    def statistic_at(self, k, x):
        """Return ``y_k = c_k^T x`` for a state (n,) or states (paths, n)."""
        return np.asarray(x, dtype=float) @ self.statistic[k]

    def multiplier(self, k, y):
        """Physical ``alpha_k(y)`` (scalar or array) from the table."""
        z = self.normalized(k, y)
        return self.sign * np.interp(z, self.grid.points, self.alpha[k]) / self.scale

    def command(self, k, x):
        """
        Return the command ``U_k`` for the state estimate ``x`` at step k.

        Parameters
        ----------
        k : int
            Step, ``0 <= k < N``.
        x : ndarray, shape (n,)
            State estimate at step k.

        Returns
        -------
        ndarray, shape (m,)

        """
        grid = self.grid
        y = float(self.statistic[k] @ x)
        position = (self.sign * (y - self.offset) / self.scale - grid.start) / grid.step
        row = self.alpha[k]
        if position <= 0.0:
            value = row[0]
        elif position >= grid.size - 1:
            value = row[-1]
        else:
            index = int(position)
            low = row[index]
            value = low + (position - index) * (row[index + 1] - low)
        alpha = self.sign * value / self.scale
        if self.max_command is not None:
            return self._limited(k, np.array([alpha]))[0]
        return alpha * self.directions[k]

    def commands(self, k, states):
        """Return the commands of many states at step k: (paths, n) -> (paths, m)."""
        alpha = self.multiplier(k, self.statistic_at(k, states))
        if self.max_command is not None:
            return self._limited(k, np.atleast_1d(alpha))
        return alpha[:, np.newaxis] * self.directions[k]

    def success_probability(self, k, x):
        """
        Return ``P(w^T x_N >= a | y_k)`` under the (unclipped) policy, and its complement.

        Parameters
        ----------
        k : int
            Step, ``0 <= k < N`` (before the command of step k).
        x : ndarray, shape (n,) or (paths, n)
            State estimate(s).

        Returns
        -------
        (probability, complement)

        """
        z = self.normalized(k, self.statistic_at(k, x))
        return (np.interp(z, self.grid.points, self.event_probability[k]),
                np.interp(z, self.grid.points, self.event_complement[k]))

    def _node_commands(self, k):
        """Commands at every grid node of step k, shape (size, m)."""
        alpha = self.sign * self.alpha[k] / self.scale
        if self.max_command is not None:
            return self._limited(k, alpha)
        return alpha[:, np.newaxis] * self.directions[k]

    def evaluate(self, start, spread=0.0):
        """
        Return the expected energy and event probability of the policy (clipping included).

        Parameters
        ----------
        start : float
            Normalized start ``z_0``.
        spread : float
            Normalized variance of ``z_0`` (random initial state).

        Returns
        -------
        (energy, probability, complement)

        """
        def rate(k):
            return self.sign * (self._node_commands(k) @ self.rates[k]) / self.scale

        def cost(k):
            u = self._node_commands(k)
            return 0.5 * np.einsum('gi,ij,gj->g', u, self.weight, u)

        tables = evaluate(self.chain, self.grid, rate, cost)
        energy, miss, hit = at_start(self.grid, tables, start, spread)
        if self.sign > 0:
            return float(energy), float(hit), float(miss)
        return float(energy), float(miss), float(hit)
