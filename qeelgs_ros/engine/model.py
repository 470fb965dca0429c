"""
The linear-Gaussian plant, its terminal event and its initial state.

The plant is the Ito SDE on ``[0, T]``

    dX = A X dt + B u dt + Sigma^{1/2} dW,    X_0 ~ N(x0, P0),

with the effort ``E(u) = 1/2 int u^T M u dt`` where ``M = B^T Sigma^+ B``
(or a user-given SPD weight ``R``; Sigma may be singular, :func:`check_noise`), and
the terminal halfspace event
``{w^T X_T >= threshold}``.

:meth:`Model.create` checks every field with the coercions of
:mod:`~qeelgs_ros.engine.inputs`; the ``request_*`` helpers apply the same
checks to the per-query overrides of a direction, horizon or sample time.
"""

from dataclasses import dataclass, field
import math
from typing import Any, Optional

import numpy as np

from .errors import ModelError
# Re-exported: callers import the coercions from this module too.
from .inputs import (as_count, as_matrix, as_scalar, as_vector, direction,  # noqa: F401
                     is_empty, noise_covariance, numbers, positive_definite,
                     positive_semidefinite, probability, PSD_RTOL, symmetric, SYMMETRY_RTOL)
from .noise import noise_factor, range_excess, range_refusal, resolved_triangle

__all__ = ['check_noise', 'MAX_STATE_DIM', 'MAX_STEPS', 'Model', 'ModelError',
           'request_direction',
           'request_horizon', 'request_sample_time', 'STEP_RTOL', 'steps_for']

#: Relative tolerance with which ``horizon / sample_time`` must be an integer.
STEP_RTOL = 1e-9
#: Largest state dimension accepted (dense O(n^3) algebra beyond is impractical).
MAX_STATE_DIM = 2000
#: Largest number of ZOH steps ``horizon / sample_time`` accepted.
MAX_STEPS = 10_000_000


def _readonly(array):
    array = np.array(array, dtype=float)
    array.setflags(write=False)
    return array


def steps_for(horizon, sample_time, field='sample_time'):
    """Return ``N = horizon / sample_time`` when it is an integer to :data:`STEP_RTOL`."""
    ratio = horizon / sample_time
    if not ratio <= MAX_STEPS + 0.5:
        raise ModelError(
            field, f'horizon / sample_time = {ratio:.6g} steps exceeds the limit of {MAX_STEPS}')
    steps = int(round(ratio))
    if steps < 1 or abs(steps * sample_time - horizon) > STEP_RTOL * horizon:
        raise ModelError(
            field,
            f'horizon {horizon!r} is not an integer multiple of sample_time {sample_time!r} '
            f'(ratio {ratio!r})')
    if steps > MAX_STEPS:
        raise ModelError(
            field, f'horizon / sample_time = {steps} steps exceeds the limit of {MAX_STEPS}')
    return steps


def check_noise(Sigma, B, R=None):
    """
    Check that a PSD Sigma defines the energy: raise ModelError on ``system.Sigma`` if not.

    A positive definite Sigma always does.  A singular one does with an explicit
    effort weight R, and without R when range(B) lies in range(Sigma): then
    ``M = B^T Sigma^+ B`` and the energy is still the divergence of the path laws.
    Otherwise some input moves the state where no noise acts; ``B^T Sigma^+ B``
    would price that motion at zero while its divergence is infinite, and the
    refusal says so (:func:`~qeelgs_ros.engine.control.range_excess` decides, with its
    rounding tolerance).  A zero Sigma is refused with or without R.
    """
    factor = noise_factor(Sigma)
    if R is None and not resolved_triangle(factor.root):
        outside, tolerance = range_excess(factor, B)
        if outside > tolerance:
            raise ModelError('system.Sigma', range_refusal(factor.root.shape[1], Sigma.shape[0],
                                                           outside, tolerance))


@dataclass(frozen=True, eq=False)
class Model:
    """
    A validated plant, event and initial state; immutable.

    Build it with :meth:`Model.create`, which checks every field.

    Attributes
    ----------
    A : ndarray, shape (n, n)
        Drift matrix [1/s].
    B : ndarray, shape (n, m)
        Input matrix.
    Sigma : ndarray, shape (n, n)
        Diffusion covariance rate, PSD [x^2/s]; when singular and ``R`` is None,
        range(B) lies in range(Sigma) (:func:`check_noise`).
    R : ndarray, shape (m, m) or None
        Effort weight replacing ``M = B^T Sigma^+ B`` when given (SPD).
    horizon : float
        Terminal time T > 0 [s].
    w : ndarray, shape (n,)
        Event normal (nonzero).
    threshold : float
        Event level a in ``{w^T X_T >= a}``.
    x0 : ndarray, shape (n,)
        Initial mean.
    P0 : ndarray, shape (n, n) or None
        Initial covariance (PSD), independent of the noise.
    sample_time : float or None
        ZOH sample time dt; ``horizon / dt`` is an integer.
    schedule : Schedule
        The plant in time: one segment for a constant plant, else the
        segments of :meth:`from_schedule` (``A``, ``B``, ``Sigma``, ``R`` are then
        the first segment's, ``horizon`` the sum of the durations).

    """

    A: np.ndarray
    B: np.ndarray
    Sigma: np.ndarray
    R: Optional[np.ndarray]
    horizon: float
    w: np.ndarray
    threshold: float
    x0: np.ndarray
    P0: Optional[np.ndarray]
    sample_time: Optional[float]
    _schedule: Any = field(default=None, repr=False)

    @property
    def schedule(self):
        """Return the :class:`~qeelgs_ros.engine.schedule.Schedule` of the plant."""
        if self._schedule is None:
            from .schedule import Schedule  # the schedule module builds on this one
            object.__setattr__(self, '_schedule', Schedule.from_model(self))
        return self._schedule

    @property
    def segmented(self):
        """Whether the plant is a schedule of segments (not one constant plant)."""
        return self._schedule is not None and not self._schedule.constant_plant

    @property
    def state_dim(self):
        """Return the state dimension n."""
        return self.A.shape[0]

    @property
    def input_dim(self):
        """Return the input dimension m."""
        return self.B.shape[1]

    @property
    def steps(self):
        """Return the number of ZOH steps, or None without a sample time."""
        return None if self.sample_time is None else steps_for(self.horizon, self.sample_time)

    @classmethod
    def create(cls, A, B, Sigma, horizon, w, threshold=0.0, x0=None, P0=None, R=None,
               sample_time=None, state_dim=None):
        """
        Validate every field and return a :class:`Model`.

        Matrices may be nested lists or flat row-major lists (then ``state_dim``,
        or a square ``A``, fixes n, and ``len(B) / n`` gives m).  Empty ``R``,
        ``P0`` and ``x0`` and a zero ``sample_time`` mean "not given".

        Raises
        ------
        ModelError
            For the first invalid field, naming it and the reason.

        """
        n = cls._state_dim(A, state_dim)
        A = as_matrix('system.A', A, n, n)
        B_flat = numbers('system.B', B)
        if B_flat.ndim == 2:
            m = B_flat.shape[1]
        else:
            if B_flat.size == 0 or B_flat.size % n:
                raise ModelError('system.B',
                                 f'expected n*m numbers with n = {n}, got {B_flat.size}')
            m = B_flat.size // n
        B = as_matrix('system.B', B, n, m)
        Sigma = noise_covariance('system.Sigma', as_matrix('system.Sigma', Sigma, n, n))
        if not is_empty(R):
            R = positive_definite('system.R', as_matrix('system.R', R, m, m))
        else:
            R = None
        check_noise(Sigma, B, R)
        horizon = as_scalar('horizon', horizon, positive=True, allow_zero=False)
        w = direction('event.w', w, n)
        threshold = as_scalar('event.threshold', threshold)
        if is_empty(x0):
            x0 = np.zeros(n)
        else:
            x0 = as_vector('initial_state.x0', x0, length=n)
        if not is_empty(P0):
            P0 = positive_semidefinite('initial_state.P0', as_matrix('initial_state.P0', P0, n, n))
        else:
            P0 = None
        if sample_time is not None:
            sample_time = as_scalar('sample_time', sample_time, positive=True)
            if sample_time == 0.0:
                sample_time = None
            else:
                steps_for(horizon, sample_time)
        return cls(A=_readonly(A), B=_readonly(B), Sigma=_readonly(Sigma),
                   R=None if R is None else _readonly(R), horizon=horizon, w=_readonly(w),
                   threshold=threshold, x0=_readonly(x0),
                   P0=None if P0 is None else _readonly(P0), sample_time=sample_time)

    @classmethod
    def from_schedule(cls, schedule, w, threshold=0.0, x0=None, P0=None, sample_time=None,
                      horizon=None):
        """
        Validate the event, initial state and sample time of a schedule; return its Model.

        Parameters
        ----------
        schedule : Schedule
            The segments (validated by :meth:`Schedule.create`).
        horizon : float, optional
            When given (and nonzero), it must equal the sum of the durations.
        w, threshold, x0, P0, sample_time
            As in :meth:`create`; ``horizon / sample_time`` is an integer.

        Raises
        ------
        ModelError
            For the first invalid field, naming it and the reason.

        """
        from .schedule import Schedule
        if horizon is not None:
            horizon = as_scalar('horizon', horizon, positive=True)
            if horizon != 0.0:
                Schedule.create(schedule.segments, horizon)
        first = schedule.segments[0]
        model = cls.create(first.A, first.B, first.Sigma, schedule.horizon, w,
                           threshold=threshold, x0=x0, P0=P0, R=first.R,
                           sample_time=sample_time)
        object.__setattr__(model, '_schedule', schedule)
        return model

    @staticmethod
    def _state_dim(A, state_dim):
        if state_dim is not None:
            n = as_count('system.state_dim', state_dim)
        else:
            try:
                shape = numbers('system.A', A).shape
            except ModelError as error:
                raise ModelError('system.A', f'expected a square matrix; {error.reason}') from None
            if len(shape) == 2:
                n = shape[0]
            else:
                size = int(np.prod(shape))
                n = math.isqrt(size)
                if n * n != size or n == 0:
                    raise ModelError('system.A', f'{size} numbers do not form a square matrix')
        if n > MAX_STATE_DIM:
            raise ModelError('system.state_dim', f'{n} exceeds the limit of {MAX_STATE_DIM}')
        return n

    def replace(self, **changes):
        """
        Return a validated copy with some fields changed (same keywords as :meth:`create`).

        A schedule's copy keeps its segments: its matrices cannot be changed here,
        and a given horizon must equal the sum of the durations.
        """
        fields = {'w': self.w, 'threshold': self.threshold, 'x0': self.x0, 'P0': self.P0,
                  'sample_time': self.sample_time}
        if self.segmented:
            for name in ('A', 'B', 'Sigma', 'R', 'state_dim'):
                if name in changes:
                    raise ModelError(f'system.{name}', 'a schedule takes its matrices from its '
                                     'segments (system.<segment>.<field>)')
            fields.update(changes)
            return Model.from_schedule(self._schedule, **fields)
        fields.update({'A': self.A, 'B': self.B, 'Sigma': self.Sigma, 'R': self.R,
                       'horizon': self.horizon})
        fields.update(changes)
        return Model.create(**fields)

    def same_plant(self, other):
        """
        Whether ``other`` has the same Gramians: the same schedule key (bitwise).

        Two constant plants compare A, B, Sigma and R only (the horizon is a
        query's); a new x0, w, threshold or sample time keeps the Gramians.
        """
        from .schedule import same_gramians
        return same_gramians(self.schedule, other.schedule)


def request_direction(model, w):
    """Return the request's ``w``, or the model's when ``w`` is None or empty."""
    if is_empty(w):
        return model.w
    return direction('w', w, model.state_dim)


def request_horizon(model, horizon):
    """Return the request's horizon, or the model's when it is None or 0."""
    if horizon is None:
        return model.horizon
    horizon = as_scalar('horizon', horizon, positive=True)
    return model.horizon if horizon == 0.0 else horizon


def request_sample_time(model, sample_time):
    """Return the request's sample time, or the model's when it is None or 0."""
    if sample_time is None:
        return model.sample_time
    sample_time = as_scalar('sample_time', sample_time, positive=True)
    return model.sample_time if sample_time == 0.0 else sample_time
