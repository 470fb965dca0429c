"""
``~/state``: a state estimate replaces x0 (and P0) of the configured model.

The estimate is applied to the model of the parameters, never to the model
currently serving, so the answer to an estimate does not depend on the ones
before it: an empty covariance means the configured ``initial_state.P0``.
"""

from collections import deque

import numpy as np
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

from ..engine import ModelError

__all__ = ['RECENT_STATES', 'STATE_BEST_EFFORT_QOS', 'STATE_QOS', 'StateCallbacks',
           'recent_states']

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


def recent_states():
    """Return an empty memory of the last :data:`RECENT_STATES` message keys."""
    return deque(maxlen=RECENT_STATES)


class StateCallbacks:
    """The ``~/state`` side of the qeelgs nodes (a mixin)."""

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
        except ModelError as error:
            self.get_logger().warning(f'~/state: ignored: {error}', throttle_duration_sec=1.0)
            self._stats.note(error=f'state: {error}')
