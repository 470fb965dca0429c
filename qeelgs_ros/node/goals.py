"""
Goal bookkeeping of the two actions: one goal at a time, preemption, stop reasons, end states.

:data:`STOP_OUTCOMES` is the one table from the reason a goal stopped to its
terminal state and the words of its result message.
"""

import threading

from rclpy.action import CancelResponse

from .spinning import GONE

__all__ = ['CANCEL_SETTLE_TIMEOUT', 'GoalRun', 'GoalSlot', 'STOP_OUTCOMES', 'stop_outcome',
           'terminate']

#: Longest wait [s] for the action server to mark a goal as canceling.
CANCEL_SETTLE_TIMEOUT = 1.0

#: Stop reason -> (terminal state, message).  Any other reason (an internal error)
#: aborts with the reason itself as the message.
STOP_OUTCOMES = {
    'canceled': ('canceled', 'canceled'),
    'preempted': ('abort', 'preempted by a newer goal'),
    'shutdown': ('abort', 'node shutting down'),
    'deactivated': ('abort', 'node deactivated'),
}


def stop_outcome(reason):
    """Return ``(terminal state, message)`` of a goal stopped for ``reason``."""
    return STOP_OUTCOMES.get(reason, ('abort', str(reason)))


def _key(goal_handle):
    return bytes(goal_handle.goal_id.uuid)


class GoalRun:
    """Stop flag and wake-up event of one goal."""

    def __init__(self, goal_handle):
        self.goal_handle = goal_handle
        self.wake = threading.Event()
        self.stop_reason = None
        self._lock = threading.Lock()

    def stop(self, reason):
        """Record the reason to end the goal (the first one wins) and wake it."""
        with self._lock:
            if self.stop_reason is None:
                self.stop_reason = reason
        self.wake.set()


class GoalSlot:
    """
    One goal at a time for one action; a newer goal preempts the running one.

    Goals are executed as executor tasks (outside any callback group), so the
    serialization is this slot's ``execute_lock``: a preempted goal is woken at
    once and leaves within one step, then the newer goal runs.
    """

    def __init__(self):
        self._lock = threading.Lock()
        self.execute_lock = threading.Lock()
        self._runs = {}
        self._active = None

    def accept(self, goal_handle):
        """Handle-accepted callback: stop the running goal, then execute this one."""
        run = GoalRun(goal_handle)
        with self._lock:
            previous, self._active = self._active, run
            self._runs[_key(goal_handle)] = run
        if previous is not None:
            previous.stop('preempted')
        goal_handle.execute()

    def cancel(self, goal_handle):
        """Cancel callback: always accepted; the goal stops at its next check."""
        run = self._runs.get(_key(goal_handle))
        if run is not None:
            run.stop('canceled')
        return CancelResponse.ACCEPT

    def run_of(self, goal_handle):
        """Return the stop flag of an accepted goal."""
        return self._runs.get(_key(goal_handle)) or GoalRun(goal_handle)

    def release(self, goal_handle):
        """Forget a finished goal."""
        with self._lock:
            self._runs.pop(_key(goal_handle), None)
            if self._active is not None and self._active.goal_handle is goal_handle:
                self._active = None

    def stop_all(self, reason):
        """Stop every goal of this action."""
        with self._lock:
            runs = list(self._runs.values())
        for run in runs:
            run.stop(reason)

    @property
    def busy(self):
        """Whether a goal is running or waiting."""
        return self._active is not None


def terminate(goal_handle, how, logger):
    """
    Set the goal's terminal state (``'succeed'``, ``'abort'`` or ``'canceled'``).

    A cancel is honoured once the server has marked the goal as canceling
    (just after the cancel callback returns); otherwise the goal is aborted.
    Never raises: when the context is already down there is nobody to tell,
    which is logged.
    """
    try:
        if how == 'canceled':
            waited = threading.Event()
            for _ in range(int(CANCEL_SETTLE_TIMEOUT / 0.001)):
                if goal_handle.is_cancel_requested or not goal_handle.is_active:
                    break
                waited.wait(0.001)
            if goal_handle.is_cancel_requested:
                goal_handle.canceled()
                return
            how = 'abort'
        if goal_handle.is_active:
            getattr(goal_handle, how)()
    except GONE as error:
        logger.debug(f'goal end not delivered ({how}): {error}')
