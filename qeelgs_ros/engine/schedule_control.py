"""
Controls of a piecewise-constant plant: the piecewise matched filter and optimal ZOH sequences.

Segment k's matched filter is the constant plant's with ``w`` replaced by
``Psi(T, t_k)^T w``; on the sampled grid, each run of steps inside one segment is
that segment's :func:`~qeelgs_ros.engine.control.zoh_sequence`, each straddling
step its own held command.  ``docs/segments.md`` gives the mathematics.
"""

from dataclasses import dataclass
import math

import numpy as np

from .control import ContinuousControl, zoh_sequence
from .errors import ModelError
from .schedule_gramians import RunItem

__all__ = ['sampled_zoh_sequence', 'schedule_control', 'ScheduleControl']


@dataclass(frozen=True)
class ScheduleControl:
    """
    The piecewise matched filter ``u*(s) = beta M_k^+ B_k^T Psi(T, s)^T w`` on segment k.

    Attributes
    ----------
    pieces : tuple of ContinuousControl
        Segment k's filter, with ``w`` replaced by ``Psi(T, t_k)^T w`` and the
        horizon by ``t_k`` (its end): ``Psi(T, s) = Psi(T, t_k) e^{A_k (t_k - s)}``.
    boundaries : ndarray, shape (K+1,)
    beta : float
    energy : float
        ``1/2 int u^T M(t) u dt = beta^2 (w^T W_c w) / 2``.
    shift : float
        Terminal mean shift ``beta w^T W_c w``.

    """

    pieces: tuple
    boundaries: np.ndarray
    beta: float
    energy: float
    shift: float

    @property
    def horizon(self):
        """Return T [s], the end of the last segment."""
        return float(self.boundaries[-1])

    def at(self, times):
        """
        Evaluate ``u*(t)`` for times in ``[0, T]`` (at a boundary, the later segment's value).

        Returns
        -------
        ndarray, shape (len(times), m)

        """
        times = np.atleast_1d(np.asarray(times, dtype=float))
        horizon = float(self.boundaries[-1])
        if times.ndim != 1 or not (np.isfinite(times).all() and (
                times.size == 0 or (times.min() >= 0.0
                                    and times.max() <= horizon * (1 + 1e-12)))):
            raise ModelError('times', f'must be a flat list of times in [0, {horizon}]')
        index = np.searchsorted(self.boundaries[1:-1], times, side='right')
        out = np.zeros((times.size, self.pieces[0].gain.shape[0]))
        for k, piece in enumerate(self.pieces):
            chosen = index == k
            if chosen.any():
                out[chosen] = piece.at(np.minimum(times[chosen], piece.horizon))
        return out


def schedule_control(grams, cache, w, beta, horizon=None):
    """
    Return the :class:`ScheduleControl` of gain beta for direction w on ``[0, horizon]``.

    Parameters
    ----------
    grams : HorizonGramians
        Of :meth:`ScheduleGramians.horizon` (for ``w^T W_c w``).
    cache : ScheduleGramians
        The schedule's Gramians (its segments' transitions and gains).
    w : ndarray, shape (n,)
        Event normal.
    beta : float
        Gain of the filter (``z_gap sqrt(v) / (w^T W_c w)`` for the optimum).
    horizon : float, optional
        T [s]; the schedule's by default, else the schedule cut there (``grams``
        are then the cut schedule's).

    """
    schedule = cache.schedule
    if horizon is not None:
        schedule = schedule.until(horizon)
    boundaries = schedule.boundaries
    transitions = [part.transition for part in cache.segment_horizons(schedule.horizon)]
    seeds = [np.asarray(w, dtype=float)]
    for transition in transitions[:0:-1]:
        seeds.append(transition.T @ seeds[-1])
    seeds = seeds[::-1]
    w_wc_w = float(np.asarray(w) @ grams.W @ np.asarray(w))
    pieces = tuple(
        ContinuousControl(A=segment.A, gain=segment_cache.effort.gain, w=seed,
                          horizon=float(end), beta=beta, energy=math.nan, shift=math.nan)
        for segment, segment_cache, seed, end in zip(
            schedule.segments, cache.segment_caches, seeds, boundaries[1:]))
    return ScheduleControl(pieces=pieces, boundaries=boundaries, beta=beta,
                           energy=0.5 * beta * beta * w_wc_w, shift=beta * w_wc_w)


def sampled_zoh_sequence(sampled, w, shift, w_gram_w, metric='zoh', exact_weights=None):
    """
    Return the optimal ZOH sequence of the time-varying chain reaching a terminal mean shift.

    ``U_j = lambda gain_j g_j`` with ``g_j = Phi(T, t_{j+1})^T w`` and the step's
    gain (``M_j^+ B_d,j^T`` with ``M_j = dt M`` inside a segment or ``M_step`` on a
    straddling step, for ``zoh``; ``M_d,j^+ B_d,j^T`` for ``discrete``).

    Parameters
    ----------
    sampled : SampledSchedule
        The time-varying chain.
    w : ndarray, shape (n,)
        Event normal.
    shift : float
        Required terminal mean shift delta.
    w_gram_w : float
        ``w^T W w`` of the metric's Gramian.
    metric : {'zoh', 'discrete'}
        The energy the sequence minimizes.
    exact_weights : sequence of (ndarray or None), optional
        Per segment, an effort weight given exactly (an ill-conditioned ``R``):
        the ``zoh`` energy of a run inside that segment is then summed from it
        (:func:`~qeelgs_ros.engine.control.zoh_sequence`'s ``weight``).

    Returns
    -------
    u : ndarray, shape (N, m)
    energy : float
        The metric's energy, summed from u.
    realized_shift : float
        ``sum_j g_j^T B_d,j U_j``, summed from u.

    """
    rows, energies, shifts = [], [], []
    w = np.asarray(w, dtype=float)
    for item in sampled.items:
        seed = item.after.T @ w
        if isinstance(item, RunItem):
            grams = item.gramians
            if metric == 'zoh':
                root = math.sqrt(grams.chain.sample_time) * item.effort.weight_root
                gain = grams.gain_zoh
            else:
                root, gain = grams.chain_effort.weight_root, grams.chain_effort.gain
            exact = None
            if metric == 'zoh' and exact_weights is not None:
                exact = exact_weights[item.segment]
            u, energy, realized = zoh_sequence(item.A_d, item.B_d, gain, root, seed, shift,
                                               w_gram_w, item.count, weight=exact,
                                               weight_scale=grams.chain.sample_time)
        else:
            if metric == 'zoh':
                root, gain = item.zoh_weight_root, item.gain_zoh
            else:
                root, gain = item.chain_effort.weight_root, item.chain_effort.gain
            u = (shift / w_gram_w) * (gain @ seed)[None, :]
            weighted = root @ u[0]
            energy = 0.5 * float(weighted @ weighted)
            realized = float(seed @ item.B_d @ u[0])
        rows.append(u)
        energies.append(energy)
        shifts.append(realized)
    return np.vstack(rows), math.fsum(energies), math.fsum(shifts)
