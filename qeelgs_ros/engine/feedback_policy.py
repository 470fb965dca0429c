"""
A sampled closed-loop policy: the table of the dynamic program, applied to states.

:func:`.feedback_dp.solve` tabulates ``alpha_k(z)`` on its grid; the policy maps a
state estimate ``x`` at step k to the command ``U_k = alpha_k(y_k) gain g_k``
(``y_k = c_k^T x``), gives the success probability ``P(y_N >= a | y_k)`` under
itself, clips commands, and evaluates itself exactly on the chain.
"""

from dataclasses import dataclass, replace
from typing import Optional

import numpy as np

from .feedback_dp import at_start, evaluate, StatisticChain
from .feedback_grid import Grid

__all__ = ['FeedbackPolicy']


@dataclass(frozen=True, eq=False)
class FeedbackPolicy:
    """
    A sampled closed-loop policy: ``U_k = alpha_k(y_k) gain g_k`` with ``y_k = c_k^T x``.

    ``alpha`` is tabulated on a uniform grid of ``z = sign (y - offset) / scale``
    and interpolated linearly; commands are clipped elementwise to
    ``[-max_command, max_command]`` when that is set.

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
    max_command : float or None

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
    max_command: Optional[float] = None

    @property
    def steps(self):
        """Return N."""
        return self.alpha.shape[0]

    def with_max_command(self, max_command):
        """Return the same policy with its commands clipped to ``+-max_command`` (None: off)."""
        if max_command is not None and not max_command > 0.0:
            raise ValueError('max_command must be > 0')
        return replace(self, max_command=max_command)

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
        u = (self.sign * value / self.scale) * self.directions[k]
        if self.max_command is not None:
            u = np.clip(u, -self.max_command, self.max_command)
        return u

    def commands(self, k, states):
        """Return the commands of many states at step k: (paths, n) -> (paths, m)."""
        alpha = self.multiplier(k, self.statistic_at(k, states))
        u = alpha[:, np.newaxis] * self.directions[k]
        if self.max_command is not None:
            u = np.clip(u, -self.max_command, self.max_command)
        return u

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
        u = alpha[:, np.newaxis] * self.directions[k]
        if self.max_command is not None:
            u = np.clip(u, -self.max_command, self.max_command)
        return u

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
