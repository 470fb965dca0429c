"""
The sampled chain of a piecewise-constant plant: its grid plan and its records.

A grid ``j dt`` splits into runs of whole steps inside one segment
(:class:`RunItem`: that segment's exact ZOH chain and sampled Gramians) and
steps that straddle boundaries (:class:`StraddleItem`: the sub-interval
exponentials composed, the command held across them); :func:`grid_plan` makes
that split and :class:`SampledSchedule` holds the composed factors with the
items in time order (``docs/segments.md``).  :mod:`~qeelgs_ros.engine.schedule_gramians`
builds them.
"""

from dataclasses import dataclass
import math

import numpy as np

from .cache import _dense, SampledGramians
from .control import EffortFactor
from .errors import ModelError
from .factors import Factor

__all__ = ['grid_plan', 'RunItem', 'SampledSchedule', 'SNAP_ULPS', 'StraddleItem']

_EPS = float(np.finfo(float).eps)
#: Roundings (in units of eps times the step index) within which a boundary lies on the grid.
SNAP_ULPS = 16


# -- the sample grid ---------------------------------------------------------------------


def grid_plan(boundaries, steps):
    """
    Split the ZOH grid ``j dt`` (``dt = T / N``) into runs inside segments and straddling steps.

    A boundary within :data:`SNAP_ULPS` roundings of a grid point (``|t / dt - j| <=
    SNAP_ULPS eps max(1, j)``, the rounding of a sum of durations) is taken to lie
    on it; any other boundary, however close, makes a straddling step, whose tiny
    sub-interval is discretized exactly, so moving it costs no accuracy.

    Parameters
    ----------
    boundaries : array_like, shape (K+1,)
        ``0 = t_0 < ... < t_K = T`` [s].
    steps : int
        N.

    Returns
    -------
    list of tuple
        In time order: ``('run', k, start, count)`` for ``count`` whole steps from
        step ``start`` inside segment k, ``('straddle', start, ((k, h), ...))`` for
        the step ``start`` made of sub-intervals of length h [s] in segments k.

    """
    boundaries = np.asarray(boundaries, dtype=float)
    horizon = float(boundaries[-1])
    dt = horizon / steps
    position = boundaries / dt
    nearest = np.rint(position)
    aligned = np.abs(position - nearest) <= SNAP_ULPS * _EPS * np.maximum(1.0, nearest)
    position = np.where(aligned, nearest, position)
    times = np.where(aligned, nearest * dt, boundaries)
    times[-1] = horizon
    count = len(boundaries) - 1
    items = []
    step, segment = 0, 0
    while step < steps:
        while segment + 1 < count and position[segment + 1] <= step:
            segment += 1
        whole = int(math.floor(position[segment + 1])) - step
        if whole >= 1:
            items.append(('run', segment, step, whole))
            step += whole
            continue
        start, end = step * dt, horizon if step + 1 == steps else (step + 1) * dt
        pieces = []
        for index in range(segment, count):
            if times[index] >= end:
                break
            length = min(float(times[index + 1]), end) - max(float(times[index]), start)
            if length > 0.0:
                pieces.append((index, length))
        items.append(('straddle', step, tuple(pieces)))
        step += 1
    return items


# -- records -----------------------------------------------------------------------------


@dataclass(frozen=True)
class RunItem:
    """
    ``count`` grid steps from step ``start``, all inside segment ``segment``.

    ``gramians`` are the segment's :class:`SampledGramians` of this many steps
    (its chain ``A_d``, ``B_d``, gains and factors, summed by doubling);
    ``effort`` is the segment's effort weight (``M = effort.weight_root^T
    effort.weight_root``); ``after`` is the transition from the end of the run to T.
    """

    segment: int
    start: int
    count: int
    gramians: SampledGramians
    effort: EffortFactor
    after: np.ndarray

    @property
    def A_d(self):
        """Return the step's transition, shape (n, n)."""
        return self.gramians.chain.A_d

    @property
    def B_d(self):
        """Return the step's input matrix, shape (n, m)."""
        return self.gramians.chain.B_d


@dataclass(frozen=True)
class StraddleItem:
    """
    One grid step that crosses segment boundaries, discretized exactly.

    With sub-intervals ``(k_i, h_i)`` in time order and ``E_i = e^{A_{k_i} h_i}``,
    ``A_d = E_p ... E_1``, ``B_d = sum_i E_p ... E_{i+1} Gamma_i B_{k_i}``,
    ``Sigma_d = sum_i (E_p ... E_{i+1}) Sigma_d,i (E_p ... E_{i+1})^T``; the held
    command costs ``1/2 U^T M_step U`` with ``M_step = sum_i h_i M_{k_i} = G^T G``.

    Attributes
    ----------
    start : int
        The step's index.
    pieces : tuple of (int, float)
        Segment index and sub-interval length [s].
    A_d, B_d : ndarray, shapes (n, n), (n, m)
    B_d_error : float
        Bound of the error of each row of ``B_d``.
    Sigma_d_factor : Factor
    zoh_weight_root : ndarray, shape (k, m)
        G of ``M_step = G^T G`` (the true continuous energy of the held command).
    gain_zoh : ndarray, shape (m, n)
        ``M_step^+ B_d^T``.
    zoh_factor : Factor
        Factor of ``B_d M_step^+ B_d^T``.
    chain_effort : EffortFactor
        ``M_d = B_d^T Sigma_d^-1 B_d`` of the step (the chain's KL).
    after : ndarray, shape (n, n)
        Transition from the end of the step to T.

    """

    start: int
    pieces: tuple
    A_d: np.ndarray
    B_d: np.ndarray
    B_d_error: float
    Sigma_d_factor: Factor
    zoh_weight_root: np.ndarray
    gain_zoh: np.ndarray
    zoh_factor: Factor
    chain_effort: EffortFactor
    after: np.ndarray

    @property
    def count(self):
        """Return 1 (one step)."""
        return 1


@dataclass(frozen=True)
class SampledSchedule:
    """
    Sampled-data quantities of a schedule for (T, dt): the time-varying chain and both metrics.

    ``V_N_factor``, ``W_zoh_factor`` and ``W_discrete_factor`` are what
    :class:`SampledGramians` holds under the same names (``V_N`` equals ``V_T``);
    ``items`` is the chain in time order (:class:`RunItem`, :class:`StraddleItem`).
    """

    steps: int
    sample_time: float
    items: tuple
    V_N_factor: Factor
    W_zoh_factor: Factor
    W_discrete_factor: Factor
    doublings: int

    V_N = _dense('V_N_factor', '``V_N``, shape (n, n).')
    W_zoh = _dense('W_zoh_factor', '``W_zoh``, shape (n, n).')
    W_discrete = _dense('W_discrete_factor', '``W_discrete``, shape (n, n).')

    @property
    def constant(self):
        """Return the one :class:`SampledGramians` of a chain that never changes (one run)."""
        if len(self.items) == 1 and isinstance(self.items[0], RunItem):
            return self.items[0].gramians
        raise ModelError('sample_time', f'the sampled chain of this schedule changes '
                         f'{len(self.items) - 1} times within the horizon: it has no one '
                         '(A_d, B_d); step its items in order')

    @property
    def chain(self):
        """Return the ZOH chain of a constant plant (see :attr:`constant`)."""
        return self.constant.chain

    @property
    def chain_effort(self):
        """Return the chain's effort factor ``M_d`` of a constant plant."""
        return self.constant.chain_effort

    @property
    def gain_zoh(self):
        """Return ``M^+ B_d^T / dt`` of a constant plant."""
        return self.constant.gain_zoh
