"""
``~/state``: a state estimate replaces x0 (and P0) of the configured model.

The estimate is applied to the model of the parameters, never to the model
currently serving, so the answer to an estimate does not depend on the ones
before it: an empty covariance means the configured ``initial_state.P0``.

The newest accepted estimate is also kept with its time of arrival
(:class:`LatestEstimate`) for the closed-loop execution, whose
:class:`StatePredictor` turns it into the state of each step: the estimate
itself when a new one has come and is fresh, else the last state propagated
one step through the ZOH chain with the command held over that step.
"""

from collections import deque
from dataclasses import dataclass

import numpy as np
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

from ..engine import ModelError

__all__ = ['ESTIMATE_KINDS', 'LatestEstimate', 'RECENT_STATES', 'STATE_BEST_EFFORT_QOS',
           'STATE_QOS', 'StateCallbacks', 'StatePredictor', 'recent_states']

#: Reliable, keep last 10: once matched, nothing a reliable publisher sends is lost
#: unless more than 10 estimates arrive between two callbacks (then the newest count).
STATE_QOS = QoSProfile(depth=10, history=HistoryPolicy.KEEP_LAST,
                       reliability=ReliabilityPolicy.RELIABLE)
#: A second subscription takes best-effort publishers (sensor-style estimators), which a
#: reliable subscription does not match; a reliable publisher is matched by both and the
#: second copy of its message is skipped.
STATE_BEST_EFFORT_QOS = QoSProfile(depth=10, history=HistoryPolicy.KEEP_LAST,
                                   reliability=ReliabilityPolicy.BEST_EFFORT)

#: Messages remembered (by publisher time stamp and sequence number) to skip the second
#: copy of a reliable publisher's message.
RECENT_STATES = 32

_FIELDS = {'initial_state.x0': 'mean', 'initial_state.P0': 'covariance'}


#: What the state of a step is: a new estimate, or the prediction (none new, or too old).
ESTIMATE_KINDS = ('measured', 'predicted', 'stale')


def recent_states():
    """Return an empty memory of the last :data:`RECENT_STATES` message keys."""
    return deque(maxlen=RECENT_STATES)


@dataclass(frozen=True)
class LatestEstimate:
    """
    The newest accepted state estimate.

    Attributes
    ----------
    mean : ndarray, shape (n,)
        The estimated state.
    received : int
        Time of arrival on the node's clock [ns].
    sequence : int
        Number of the estimate (increases with each accepted one).

    """

    mean: np.ndarray
    received: int
    sequence: int


class StatePredictor:
    """
    The state ``x_k`` of each step of a feedback execution, from the estimates on ``~/state``.

    At step k the newest estimate is ``x_k`` ("measured") when it arrived after
    the one used before and is at most ``timeout`` old.  Otherwise ``x_k`` is
    predicted by the exact ZOH chain of the plan's sample time,

        x_k = A_d x_{k-1} + B_d u_{k-1},

    from the state of the previous step and the command held over it (the
    last one sent; zeros before the first), "predicted" when no new estimate
    came, "stale" when the newest one is older than ``timeout``.  The noise
    is not predicted: the prediction is the conditional mean.

    Parameters
    ----------
    A_d : ndarray, shape (n, n)
    B_d : ndarray, shape (n, m)
        The ZOH chain of the sample time.
    timeout : int
        Largest age of a usable estimate [ns] (``state_timeout``).

    """

    def __init__(self, A_d, B_d, timeout):
        self.A_d = A_d
        self.B_d = B_d
        self.timeout = timeout
        self.state = None
        self.held = np.zeros(B_d.shape[1])
        self._seen = None

    def hold(self, command):
        """Record the command sent at this step (held by the plant until the next one)."""
        self.held = np.asarray(command, dtype=float)

    def advance(self, latest, now):
        """
        Return ``(x_k, kind)`` of the next step, kind one of :data:`ESTIMATE_KINDS`.

        Parameters
        ----------
        latest : LatestEstimate or None
            The newest estimate received.
        now : int
            The node's time [ns].

        Raises
        ------
        ModelError
            ``state: ...`` when there is nothing to start from: no estimate at
            all, or only one older than ``timeout``, before the first state.

        """
        age = None if latest is None else now - latest.received
        if latest is not None and latest.sequence != self._seen and age <= self.timeout:
            self._seen = latest.sequence
            self.state = latest.mean
            return self.state, 'measured'
        if self.state is None:
            if latest is None:
                raise ModelError('state', 'no state estimate on ~/state before the first step '
                                          '(a feedback execution starts from one)')
            raise ModelError('state', f'the newest estimate on ~/state is {age * 1e-9:.3g} s '
                                      f'old, more than state_timeout = {self.timeout * 1e-9:g} s:'
                                      ' no state to start from')
        self.state = self.A_d @ self.state + self.B_d @ self.held
        return self.state, 'stale' if age > self.timeout else 'predicted'


class StateCallbacks:
    """The ``~/state`` side of the qeelgs nodes (a mixin)."""

    def forget_latest_state(self):
        """Forget the newest estimate (a feedback execution then waits for a new one)."""
        self._latest_state = None

    @property
    def latest_state(self):
        """Return the newest accepted estimate (:class:`LatestEstimate`), or None."""
        return self._latest_state

    def state_info_callback(self, msg, info):
        """
        Subscription callback of ``~/state``: apply each published message once.

        A reliable publisher is matched by both subscriptions; the copy whose
        ``(source_timestamp, publication_sequence_number)`` was among the last
        :data:`RECENT_STATES` messages is skipped.
        """
        key = (info['source_timestamp'], info['publication_sequence_number'])
        if key in self._recent_states:
            return
        self._recent_states.append(key)
        self.state_callback(msg)

    def state_callback(self, msg):
        """
        Take x0 (and P0, when the covariance is not empty) from a state estimate.

        The estimate replaces ``initial_state.x0`` (and ``initial_state.P0``) of
        the configured model; the new solver keeps the Gramians.  It outlives
        parameter updates that leave ``initial_state.*`` alone.
        """
        try:
            with self._lock:
                configured, solver = self._configured, self._solver
                if configured is None or solver is None:
                    raise ModelError('state', self.inactive_reason() or 'no model configured')
                n = configured.state_dim
                if len(msg.mean) != n:
                    raise ModelError('mean', f'expected {n} numbers, got {len(msg.mean)}')
                if len(msg.covariance) not in (0, n * n):
                    raise ModelError('covariance', f'expected 0 or {n * n} numbers ({n}x{n} '
                                                   f'row-major), got {len(msg.covariance)}')
                estimate = {'x0': np.asarray(msg.mean, dtype=float)}
                if len(msg.covariance):
                    estimate['P0'] = np.asarray(msg.covariance, dtype=float)
                try:
                    model = configured.replace(**estimate)
                except ModelError as error:
                    raise ModelError(_FIELDS.get(error.field, error.field), error.reason) from None
                self._solver = solver.with_model(model)
                self._state_estimate = {'x0': model.x0}
                if 'P0' in estimate:
                    self._state_estimate['P0'] = model.P0
                self._state_generation += 1
                self._latest_state = LatestEstimate(
                    mean=np.array(model.x0, dtype=float),
                    received=self.get_clock().now().nanoseconds,
                    sequence=self._state_generation)
        except ModelError as error:
            self.get_logger().warning(f'~/state: ignored: {error}', throttle_duration_sec=1.0)
            self._stats.note(error=f'state: {error}')
