"""
Piecewise-constant plants: a schedule of segments, each a constant (A, B, Sigma, R).

On ``[0, T]`` with boundaries ``0 = t_0 < t_1 < ... < t_K = T`` the plant is

    dX = A_k X dt + B_k u dt + Sigma_k^{1/2} dW,   t in [t_{k-1}, t_k),

with the effort ``E(u) = 1/2 int u^T M(t) u dt``, ``M = B_k^T Sigma_k^-1 B_k`` on
segment k (or the segment's SPD ``R_k``).  Every segment is checked with the
coercions of :meth:`~qeelgs_ros.engine.model.Model.create`, its messages
naming ``system.<segment>.<field>``; all segments share the state and input
dimensions, and the horizon is the sum of the durations.
"""

from contextlib import contextmanager
from dataclasses import dataclass, field
import math
import re

import numpy as np

from .errors import ModelError
from .feedback_memo import array_key
from .model import Model, STEP_RTOL

__all__ = ['check_segment_name', 'MAX_SEGMENTS', 'RESERVED_NAMES', 'same_gramians', 'Schedule',
           'ScheduleFeedbackError', 'Segment', 'SEGMENT_FIELDS', 'SEGMENT_NAME', 'segment_fields']

#: Largest number of segments of a schedule.
MAX_SEGMENTS = 1000
#: A segment name: a parameter-name component (letters, digits, underscores).
SEGMENT_NAME = re.compile(r'[A-Za-z][A-Za-z0-9_]*\Z')
#: Names of the single-plant ``system`` fields, which a segment may not take.
RESERVED_NAMES = frozenset({'A', 'B', 'Sigma', 'R', 'state_dim', 'segments', 'duration'})
#: The parameters of one segment, ``system.<segment>.<field>``, in the order of the table.
SEGMENT_FIELDS = ('duration', 'A', 'B', 'Sigma', 'R')
#: The fields of :meth:`Model.create` and the segment fields they stand for.
_FIELDS = {'system.A': 'A', 'system.B': 'B', 'system.Sigma': 'Sigma', 'system.R': 'R',
           'system.state_dim': 'state_dim', 'horizon': 'duration'}


def check_segment_name(name):
    """Refuse a segment name that is not a parameter-name component or is reserved."""
    if not isinstance(name, str) or not SEGMENT_NAME.match(name):
        raise ModelError('system.segments', f'segment name {name!r} is not a name of '
                         'letters, digits and underscores starting with a letter')
    if name in RESERVED_NAMES:
        raise ModelError('system.segments', f'segment name {name!r} is reserved for a '
                         f'field of system ({", ".join(sorted(RESERVED_NAMES))})')


class ScheduleFeedbackError(ModelError):
    """
    The closed loop of a schedule of several segments is not computed.

    The feedback reduction and its dynamic program take one constant plant;
    the open-loop answers of a schedule stand, the closed-loop ones are absent
    with this reason (never the figures of one segment for the whole horizon).
    """

    def __init__(self, schedule):
        super().__init__('system.segments', (
            f'the closed loop of a schedule of {len(schedule)} segments '
            f'({", ".join(schedule.names)}) is not computed: the feedback reduction takes one '
            'constant plant; the open-loop figures hold'))


@contextmanager
def segment_fields(name):
    """Re-raise a :class:`ModelError` of a plant field as the field of segment ``name``."""
    try:
        yield
    except ModelError as error:
        part = _FIELDS.get(error.field)
        if part is None:
            raise
        raise type(error)(f'system.{name}.{part}', error.reason) from None


def _plant_field(name, doc):
    """Return a property reading the field ``name`` of the segment's plant."""
    def field(self):
        return getattr(self.plant, name)
    field.__doc__ = doc
    return property(field)


@dataclass(frozen=True, eq=False)
class Segment:
    """
    One constant stretch of a schedule; immutable.

    Build it with :meth:`Segment.create`, which checks every field.

    Attributes
    ----------
    name : str
        The segment's name (a parameter-name component, e.g. ``coast``).
    duration : float
        Its length d > 0 [s].
    A, B, Sigma, R : ndarray or None
        The segment's matrices, as the attributes of :class:`Model` of the same names.
    plant : Model
        The segment as a constant plant on ``[0, duration]`` (its Gramians are
        those of :class:`~qeelgs_ros.engine.cache.GramianCache`).

    """

    name: str
    duration: float
    plant: Model

    @classmethod
    def create(cls, name, duration, A, B, Sigma, R=None, state_dim=None):
        """
        Validate every field and return a :class:`Segment`.

        Matrices take the forms :meth:`Model.create` accepts.

        Raises
        ------
        ModelError
            For the first invalid field, named ``system.<name>.<field>``.

        """
        check_segment_name(name)
        with segment_fields(name):
            # Model.create checks the matrices exactly as for a constant plant.
            n = Model._state_dim(A, state_dim)
            plant = Model.create(A, B, Sigma, horizon=duration, w=np.eye(n)[0], R=R,
                                 state_dim=state_dim)
        return cls(name=name, duration=plant.horizon, plant=plant)

    @classmethod
    def from_model(cls, model, name='plant'):
        """Return the segment of a constant plant on its whole horizon (``model`` is its plant)."""
        return cls(name=name, duration=model.horizon, plant=model)

    A = _plant_field('A', 'Return the drift matrix, shape (n, n).')
    B = _plant_field('B', 'Return the input matrix, shape (n, m).')
    Sigma = _plant_field('Sigma', 'Return the diffusion covariance rate, shape (n, n).')
    R = _plant_field('R', 'Return the effort weight, shape (m, m), or None.')

    @property
    def key(self):
        """Return a hashable key of the duration and the arrays (bitwise)."""
        return array_key(self.duration, self.A, self.B, self.Sigma, self.R)

    def with_duration(self, duration):
        """Return the same segment with another (validated) duration."""
        return Segment.create(self.name, duration, self.A, self.B, self.Sigma, self.R)


@dataclass(frozen=True, eq=False)
class Schedule:
    """
    An ordered sequence of segments on ``[0, T]``; immutable and hashable.

    Two schedules are equal when their names, durations and arrays are equal bit
    for bit; :attr:`key` leaves out the names (the Gramians do not depend on them).

    Attributes
    ----------
    segments : tuple of Segment
        In time order.
    constant_plant : bool
        The one-segment schedule of a constant plant (:meth:`from_model`): its
        segment holds on any horizon, so a query may ask beyond its duration.
        A schedule of segments ends at its horizon.

    """

    segments: tuple
    constant_plant: bool = field(default=False, compare=False)

    @classmethod
    def create(cls, segments, horizon=None):
        """
        Validate a sequence of segments and return a :class:`Schedule`.

        Parameters
        ----------
        segments : sequence of Segment
            At least one; distinct names; the same state and input dimensions.
        horizon : float, optional
            When given, it must equal the sum of the durations to
            :data:`~qeelgs_ros.engine.model.STEP_RTOL` relative.

        Raises
        ------
        ModelError
            Naming the segment or ``horizon`` and the reason.

        """
        segments = tuple(segments)
        if not segments:
            raise ModelError('system.segments', 'a schedule needs at least one segment')
        if len(segments) > MAX_SEGMENTS:
            raise ModelError('system.segments', f'{len(segments)} segments exceed the limit '
                             f'of {MAX_SEGMENTS}')
        first = segments[0]
        seen = set()
        for segment in segments:
            if not isinstance(segment, Segment):
                raise ModelError('system.segments', f'expected Segment, got '
                                 f'{type(segment).__name__}')
            if segment.name in seen:
                raise ModelError('system.segments', f'segment {segment.name!r} appears twice')
            seen.add(segment.name)
            for part, index, label in (('A', 0, 'state'), ('B', 1, 'input')):
                size, expected = segment.B.shape[index], first.B.shape[index]
                if size != expected:
                    raise ModelError(f'system.{segment.name}.{part}', (
                        f'{label} dimension {size} differs from {expected} of segment '
                        f'{first.name!r}: all segments share the state and the input'))
        schedule = cls(segments=segments)
        if horizon is not None:
            total = schedule.horizon
            if not (isinstance(horizon, (int, float)) and math.isfinite(horizon)
                    and abs(horizon - total) <= STEP_RTOL * total):
                raise ModelError('horizon', (
                    f'{horizon!r} differs from the sum of the segment durations, {total!r} '
                    f'({" + ".join(f"{s.name} {s.duration!r}" for s in segments)}); give '
                    'the durations only, or a horizon equal to their sum'))
        return schedule

    @classmethod
    def from_model(cls, model, name='plant'):
        """Return the one-segment schedule of a constant plant (the same Gramians)."""
        return cls(segments=(Segment.from_model(model, name),), constant_plant=True)

    @property
    def horizon(self):
        """Return T, the sum of the durations [s] (``math.fsum``: exactly rounded)."""
        return math.fsum(segment.duration for segment in self.segments)

    @property
    def boundaries(self):
        """Return ``0 = t_0 < t_1 < ... < t_K = T`` (exactly rounded partial sums), (K+1,)."""
        return np.array([0.0] + [math.fsum(s.duration for s in self.segments[:k + 1])
                                 for k in range(len(self.segments))])

    @property
    def names(self):
        """Return the segment names in time order."""
        return tuple(segment.name for segment in self.segments)

    @property
    def state_dim(self):
        """Return n."""
        return self.segments[0].A.shape[0]

    @property
    def input_dim(self):
        """Return m."""
        return self.segments[0].B.shape[1]

    @property
    def key(self):
        """Return a hashable key of the durations and arrays, bitwise (names left out)."""
        return tuple(segment.key for segment in self.segments)

    def __eq__(self, other):
        if not isinstance(other, Schedule):
            return NotImplemented
        return self.names == other.names and self.key == other.key

    def __hash__(self):
        return hash((self.names, self.key))

    def __len__(self):
        return len(self.segments)

    def segment_index(self, times):
        """
        Return the index of the segment active at each time (the later one at a boundary).

        Parameters
        ----------
        times : array_like, shape (k,)
            Times in ``[0, T]``; T belongs to the last segment.

        Returns
        -------
        ndarray of int, shape (k,)

        """
        times = np.asarray(times, dtype=float)
        index = np.searchsorted(self.boundaries[1:-1], times, side='right')
        return index.astype(int)

    def until(self, horizon):
        """
        Return the schedule on ``[0, horizon]``: the segments that start before it, cut there.

        Raises
        ------
        ModelError
            When horizon is not in ``(0, T]``.

        """
        total = self.horizon
        if not (isinstance(horizon, (int, float)) and 0.0 < horizon <= total * (1 + STEP_RTOL)):
            raise ModelError('horizon', (
                f'{horizon!r} is outside (0, {total!r}]: the schedule ends at the sum of its '
                'segment durations, and no plant is given beyond it'))
        if abs(horizon - total) <= STEP_RTOL * total:
            return self
        kept = []
        for start, segment in zip(self.boundaries, self.segments):
            if start >= horizon:
                break
            kept.append(segment if start + segment.duration <= horizon
                        else segment.with_duration(horizon - start))
        return Schedule.create(kept)


def same_gramians(first, second):
    """
    Whether two schedules have the same Gramians for every horizon they answer.

    Two constant plants do when their A, B, Sigma and R are equal (the horizon
    is a query's); schedules of segments when their :attr:`Schedule.key` is.
    """
    if first.constant_plant and second.constant_plant:
        one, two = first.segments[0], second.segments[0]

        def same(x, y):
            if x is None or y is None:
                return x is None and y is None
            return x.shape == y.shape and np.array_equal(x, y)
        return all(same(getattr(one, name), getattr(two, name))
                   for name in ('A', 'B', 'Sigma', 'R'))
    return first.constant_plant == second.constant_plant and first.key == second.key
