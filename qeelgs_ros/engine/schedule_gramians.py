"""
The Gramians of a piecewise-constant plant, composed from those of its segments.

With ``Psi_k = e^{A_k d_k}`` and ``G_k`` a segment's own Gramian on ``[0, d_k]``,

    Psi(T, 0) = Psi_K ... Psi_1,
    G(T) = sum_k Psi(T, t_k) G_k Psi(T, t_k)^T,   Psi(T, t_k) = Psi_K ... Psi_{k+1},

computed forward, ``G <- Psi_k G Psi_k^T + G_k``: the factor of the sum is the
QR compression of ``[Psi_k U, U_k]``, exactly the doubling step of
:mod:`~qeelgs_ros.engine.gramians` with two different transitions, so nothing
is subtracted and the row error bounds carry through.  ``V_T`` uses each
segment's Sigma, ``W_c`` each segment's ``B M^+ B^T`` (or ``B R^-1 B^T``).

The sampled chain on a grid ``dt = T / N`` is time-varying: a run of steps
inside one segment is that segment's exact ZOH chain, summed by doubling
(:meth:`GramianCache.sampled` of the segment); a step that straddles
boundaries is discretized exactly by composing the sub-interval exponentials,
the command held across all of them.  The records are those the solver reads:
:class:`~qeelgs_ros.engine.cache.HorizonGramians` for the continuous
quantities, and :class:`SampledSchedule` (the factors of
:class:`~qeelgs_ros.engine.cache.SampledGramians` and the time-varying chain)
for the sampled ones.  The controls of a schedule are in
:mod:`~qeelgs_ros.engine.schedule_control`; ``docs/segments.md`` gives the mathematics.
"""

from contextlib import nullcontext
import math

import numpy as np

from .cache import GramianCache, HorizonGramians, PERTURBATION_RUNS
from .control import effort_factor, input_rank
from .discretize import discretize_zoh
from .errors import ModelError, NumericalLimitError
from .factors import _jitter, _join, _row_norms, _Transition, Factor
from .feedback_memo import Memo
from .gramians import doublings
from .model import steps_for
from .schedule import segment_fields
from .schedule_chain import grid_plan, RunItem, SampledSchedule, SNAP_ULPS, StraddleItem
from .threads import blas_threads_for

__all__ = ['grid_plan', 'RunItem', 'ScheduleGramians', 'SampledSchedule', 'SNAP_ULPS',
           'StraddleItem']

_EPS = float(np.finfo(float).eps)


def _segment_transition(grams):
    """
    Return ``e^{A d}`` of a segment's :class:`HorizonGramians` with its error bounds.

    The transition comes from k squarings of ``e^{A tau}``; each doubles the
    first-order error (the model of :mod:`~qeelgs_ros.engine.gramians`), so
    ``|dPsi| <= (2^{k+1} - 1) eps |Psi|`` componentwise, hence in norm too.
    """
    relative = (2.0 ** (grams.doublings + 1) - 1.0) * _EPS
    matrix = grams.transition
    return _Transition(matrix, relative, relative * float(np.linalg.norm(matrix)))


def _power(step, count):
    """Return the transition ``step^count`` (bits from the most significant, as the sums)."""
    power = step
    for bit in bin(int(count))[3:]:
        power = power.times(power)
        if bit == '1':
            power = step.times(power)
    return power


def _transport(accumulated, step, own, generator=None):
    """Return the factors of ``step G step^T + G_own`` for each pair (None: ``G_own``)."""
    if accumulated is None:
        return list(own)
    return [_join(step.apply(gram, generator), part, generator)
            for gram, part in zip(accumulated, own)]


def _input_level(factor):
    """Return the largest relative row error of an effort factor (0 when it is empty)."""
    if factor is None or not factor.root.size:
        return 0.0
    rows = _row_norms(factor.root)
    return float(np.max(np.divide(factor.row_error, rows, out=np.zeros_like(rows),
                                  where=rows > 0.0)))


# -- the cache ---------------------------------------------------------------------------


class ScheduleGramians:
    """
    Gramians of one :class:`~qeelgs_ros.engine.schedule.Schedule` per horizon and sample time.

    Each segment keeps its own :class:`GramianCache`; :meth:`horizon` and
    :meth:`sampled` compose their entries.  A one-segment schedule returns the
    segment cache's records themselves, so it equals the constant plant bit for
    bit; the schedule of a constant plant (``Schedule.from_model``) answers any
    horizon, as its cache does, and names the fields as the plant does.  A
    schedule of segments answers horizons up to its own, the schedule cut there.
    Thread-safe; keeps the ``size`` most recently used entries of each kind.

    Parameters
    ----------
    schedule : Schedule
    size : int
        Entries kept of each kind, per segment cache too.
    caches : sequence of GramianCache, optional
        The segments' caches when they exist already (shared, one per segment).

    Raises
    ------
    ModelError
        When a segment's noise or effort weight cannot be factored (naming
        ``system.<segment>.<field>``).

    """

    def __init__(self, schedule, size=32, caches=None):
        self.schedule = schedule
        if caches is None:
            caches = []
            for index, segment in enumerate(schedule.segments):
                with self._fields(index):
                    caches.append(GramianCache(segment.plant, size))
        self.segment_caches = tuple(caches)
        self._horizons = Memo(size)
        self._sampled = Memo(size)

    def _fields(self, index):
        """Name errors as the segment's fields; a constant plant's keep the plant's names."""
        if self.schedule.constant_plant:
            return nullcontext()
        return segment_fields(self.schedule.segments[index].name)

    @property
    def effort(self):
        """Return the one effort factor of a constant plant (a schedule has one per segment)."""
        if len(self.segment_caches) == 1:
            return self.segment_caches[0].effort
        raise ModelError('system.segments', f'the effort weight changes between the '
                         f'{len(self.segment_caches)} segments: it has no one value; use '
                         'segment_caches[k].effort')

    def _lookup(self, memo, key, build):
        entry = memo.peek(key)
        if entry is None:
            with blas_threads_for(self.schedule.state_dim):
                entry = memo.get(key, build)
        return entry

    def horizon(self, horizon=None):
        """:class:`HorizonGramians` on ``[0, horizon]`` (the schedule's T by default)."""
        horizon = self.schedule.horizon if horizon is None else horizon
        if self.schedule.constant_plant:
            return self.segment_caches[0].horizon(horizon)
        return self._lookup(self._horizons, horizon, lambda: self._build_horizon(horizon))

    def sampled(self, horizon, sample_time):
        """:class:`SampledSchedule` for (T, dt); a schedule of segments is cut at T."""
        return self._lookup(self._sampled, (horizon, sample_time),
                            lambda: self._build_sampled(horizon, sample_time))

    def _segment_call(self, index, method, *args):
        with self._fields(index):
            return getattr(self.segment_caches[index], method)(*args)

    def segment_horizons(self, horizon):
        """Return the segments' HorizonGramians on the schedule cut at ``horizon``."""
        prefix = self.schedule.until(horizon)
        return [self._segment_call(index, 'horizon', segment.duration)
                for index, segment in enumerate(prefix.segments)]

    def _build_horizon(self, horizon):
        parts = self.segment_horizons(horizon)
        if len(parts) == 1:
            return parts[0]
        with np.errstate(over='ignore', invalid='ignore', under='ignore'):
            psi = _segment_transition(parts[0])
            grams = [parts[0].V_factor, parts[0].W_factor]
            for part in parts[1:]:
                step = _segment_transition(part)
                grams = _transport(grams, step, (part.V_factor, part.W_factor))
                psi = step.times(psi)
            V, W = grams
            squares = [float(np.linalg.norm(gram.root)) ** 2 for gram in grams]
        if not (np.isfinite(psi.matrix).all() and all(math.isfinite(x) for x in squares)):
            raise NumericalLimitError('horizon', f'the Gramians of the schedule on [0, '
                                      f'{horizon!r}] overflow (growing modes); shorten the '
                                      'horizon or the unstable segments')
        inputs = [part.W_factor_input for part in parts]
        return HorizonGramians(
            horizon=horizon, transition=psi.matrix, V_factor=V, W_factor=W,
            doublings=sum(part.doublings + 1 for part in parts) - 1,
            W_factor_input=max(inputs, key=_input_level),
            experiment=lambda: _composed_experiment(parts))

    def _build_sampled(self, horizon, sample_time):
        schedule = self.schedule
        if not schedule.constant_plant:
            schedule = schedule.until(horizon)
        steps = steps_for(horizon, sample_time)
        if len(schedule) == 1:
            grams = self._segment_call(0, 'sampled', horizon, sample_time)
            item = RunItem(segment=0, start=0, count=steps, gramians=grams,
                           effort=self.segment_caches[0].effort,
                           after=np.eye(self.schedule.state_dim))
            return SampledSchedule(steps=steps, sample_time=horizon / steps, items=(item,),
                                   V_N_factor=grams.V_N_factor,
                                   W_zoh_factor=grams.W_zoh_factor,
                                   W_discrete_factor=grams.W_discrete_factor,
                                   doublings=grams.doublings)
        dt = horizon / steps
        built = []
        with np.errstate(over='ignore', invalid='ignore', under='ignore', divide='ignore'):
            for entry in grid_plan(schedule.boundaries, steps):
                if entry[0] == 'run':
                    _, index, start, count = entry
                    grams = self._segment_call(index, 'sampled', count * dt, dt)
                    step = _power(_Transition.of(grams.chain.A_d), count)
                    own = (grams.V_N_factor, grams.W_zoh_factor, grams.W_discrete_factor)
                    built.append((entry, grams, step, own, grams.doublings))
                else:
                    parts = self._straddle(entry[2])
                    step, own = parts[0], parts[1]
                    built.append((entry, parts, step, own, parts[-1]))
            accumulated = None
            for _, _, step, own, _ in built:
                accumulated = _transport(accumulated, step, own)
            if not all(np.isfinite(x.root).all() for x in accumulated):
                raise NumericalLimitError('sample_time', 'the sampled Gramians of the schedule '
                                          'overflow')
            items = self._items(built)
        V_N, W_zoh, W_discrete = accumulated
        return SampledSchedule(steps=steps, sample_time=dt, items=tuple(items), V_N_factor=V_N,
                               W_zoh_factor=W_zoh, W_discrete_factor=W_discrete,
                               doublings=sum(entry[4] + 1 for entry in built) - 1)

    def _items(self, built):
        """Return the chain's records with the transition from each one's end to T."""
        n = self.schedule.state_dim
        after = np.eye(n)
        items = []
        for entry, data, step, _, _ in reversed(built):
            if entry[0] == 'run':
                items.append(RunItem(segment=entry[1], start=entry[2], count=entry[3],
                                     gramians=data, effort=self.segment_caches[entry[1]].effort,
                                     after=after))
            else:
                items.append(StraddleItem(start=entry[1], pieces=entry[2], after=after,
                                          **data[2]))
            after = after @ step.matrix
        return items[::-1]

    def _straddle(self, pieces):
        """
        Return ``(transition, (Sigma_d, zoh, discrete) factors, fields, doublings)`` of a step.

        ``pieces`` are (segment index, length) in time order.
        """
        segments = self.schedule.segments
        transition = None
        B_d = B_error = sigma = None
        roots, ranks = [], []
        count = 0
        for index, length in pieces:
            segment, cache = segments[index], self.segment_caches[index]
            with self._fields(index):
                chain = discretize_zoh(segment.A, segment.B, segment.Sigma, length,
                                       cache.sigma_root)
            step = _Transition.of(chain.A_d)
            count += doublings(segment.A, length) + 1
            if transition is None:
                transition, B_d, B_error = step, chain.B_d, chain.B_d_error
                sigma = chain.Sigma_d_factor
            else:
                spread = float(np.linalg.norm(step.matrix, 2))
                B_error = (spread * B_error + chain.B_d_error
                           + 2 * _EPS * float(np.linalg.norm(step.matrix @ B_d, 2)))
                B_d = step.matrix @ B_d + chain.B_d
                sigma = _join(step.apply(sigma), chain.Sigma_d_factor)
                transition = step.times(transition)
            roots.append(math.sqrt(length) * cache.effort.weight_root)
            ranks.append(None if segment.R is not None else segment.B)
        if not all(np.isfinite(x).all() for x in (transition.matrix, B_d, sigma.root)):
            raise NumericalLimitError('sample_time', 'the ZOH discretization of a step across '
                                      'segment boundaries overflows')
        zoh_root, gain, zoh_factor = _held_weight(np.vstack(roots), ranks, B_d, B_error)
        try:
            chain_effort = effort_factor(B_d, None, field='sample_time (Sigma_d)',
                                         sigma_root=sigma, input_error=B_error)
        except NumericalLimitError as error:
            raise NumericalLimitError('sample_time', error.reason) from None
        fields = {'A_d': transition.matrix, 'B_d': B_d, 'B_d_error': B_error,
                  'Sigma_d_factor': sigma, 'zoh_weight_root': zoh_root, 'gain_zoh': gain,
                  'zoh_factor': zoh_factor, 'chain_effort': chain_effort}
        return transition, (sigma, zoh_factor, chain_effort.root), fields, count - 1


def _held_weight(root, inputs, B_d, B_error):
    """
    Return ``(G, M_step^+ B_d^T, factor of B_d M_step^+ B_d^T)`` for ``M_step = G^T G``.

    The rank is decided from the inputs alone (never from the noise): m when a
    piece has an SPD weight R, else the rank of the stacked B's, whose null
    space is that of ``M_step``.
    """
    m = root.shape[1]
    n = B_d.shape[0]
    _, singular, right_t = np.linalg.svd(root, full_matrices=False)
    if any(item is None for item in inputs):
        # An SPD weight on a piece of positive length makes M_step SPD.
        rank = m
    else:
        stacked = np.vstack(inputs)
        rank = input_rank(np.linalg.svd(stacked, compute_uv=False), stacked.shape)
    pinv_root = right_t[:rank].T / singular[:rank]
    factor = B_d @ pinv_root
    gain = pinv_root @ factor.T
    if rank:
        conditioning = n + m + float(singular[0] / singular[rank - 1])
        error = np.hypot(conditioning * _EPS * _row_norms(factor),
                         B_error * float(np.linalg.norm(pinv_root, 2)))
    else:
        error = np.zeros(n)
    return root, gain, Factor(factor, error)


def _composed_experiment(parts):
    """Return the composed factors of :data:`PERTURBATION_RUNS` perturbed runs (seeded)."""
    generator = np.random.default_rng(PERTURBATION_RUNS)
    perturbed = [part.perturbed for part in parts]
    runs = []
    with np.errstate(all='ignore'):
        for run in range(PERTURBATION_RUNS):
            grams = list(perturbed[0][run])
            for part, pairs in zip(parts[1:], perturbed[1:]):
                step = _Transition.of(_jitter(part.transition, generator))
                grams = _transport(grams, step, pairs[run], generator)
            runs.append(tuple(grams))
    return runs
