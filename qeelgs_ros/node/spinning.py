"""Spinning executors: in a background thread (:class:`Spinner`) or in this one (:func:`spin`)."""

import threading

from rclpy.executors import ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

#: What rclpy raises when an entity or the context is gone.
GONE = (_rclpy.RCLError, _rclpy.InvalidHandle)

__all__ = ['GONE', 'Spinner', 'spin']


class Spinner:
    """
    Spin an executor in a background thread until :meth:`stop`.

    The thread calls ``spin_once`` in a loop, so stopping needs no call into the
    executor from another thread while it waits: :meth:`stop` sets a flag,
    triggers a guard condition of ``node`` (its empty callback ends the current
    ``spin_once``) and joins the thread; the caller then shuts the executor down.

    Parameters
    ----------
    executor : rclpy.executors.Executor
        The executor, with its nodes added.
    node : rclpy.node.Node
        One of them; it holds the wake-up guard condition.
    name : str
        Name of the thread.
    period : float
        Timeout of each ``spin_once`` [s] (a context shut down by a signal is
        noticed within it).

    """

    def __init__(self, executor, node, name='spinner', period=0.5):
        self._executor = executor
        self._node = node
        self._context = node.context
        self._period = period
        self._stop = threading.Event()
        self._wakeup = node.create_guard_condition(lambda: None)
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def _run(self):
        try:
            while not self._stop.is_set() and self._context.ok():
                self._executor.spin_once(timeout_sec=self._period)
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        except GONE:
            # The context went down while the wait set was being built: a clean end.
            if self._context.ok() and not self._stop.is_set():
                raise

    def stop(self, timeout=10.0):
        """Stop the loop and join the thread; return whether it ended."""
        self._stop.set()
        try:
            self._wakeup.trigger()
        except GONE:
            pass  # destroyed with the context already: the loop has ended
        self._thread.join(timeout)
        ended = not self._thread.is_alive()
        if ended:
            self._node.destroy_guard_condition(self._wakeup)
        return ended


def spin(executor, context):
    """
    Spin ``executor`` until shutdown; SIGINT and SIGTERM end it without a traceback.

    rclpy's signal handler shuts the context down; an executor that is building
    its wait set at that moment raises an RCLError ("the given context is not
    valid"), which is the same clean end.
    """
    try:
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except GONE:
        if context.ok():
            raise
