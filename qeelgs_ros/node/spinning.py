"""
Spinning executors: in a background thread (:class:`Spinner`) or in this one (:func:`spin`).

:class:`GroupExecutor` serves one callback group of a node whose other
entities another executor serves (the node's services of the scalar queries).
"""

import threading

from rclpy.callback_groups import CallbackGroup
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

#: What rclpy raises when an entity or the context is gone.
GONE = (_rclpy.RCLError, _rclpy.InvalidHandle)

__all__ = ['GONE', 'GroupExecutor', 'Spinner', 'ThreadCallbackGroup', 'spin']


class ThreadCallbackGroup(CallbackGroup):
    """
    A callback group that only the thread :meth:`bind` names may execute.

    The node's own executor, which sees every entity of the node, then never
    takes one of this group's requests: they belong to the thread of a
    :class:`GroupExecutor`.  Within that thread callbacks run one after the other.
    """

    def __init__(self):
        super().__init__()
        self._thread = None

    def bind(self, thread):
        """Let ``thread`` (a :class:`threading.Thread`) execute the group's callbacks."""
        self._thread = thread

    def can_execute(self, entity):
        """Whether the calling thread is the bound one."""
        return self._thread is not None and threading.current_thread() is self._thread

    def beginning_execution(self, entity):
        """Start a callback (always allowed in the bound thread)."""
        return self.can_execute(entity)

    def ending_execution(self, entity):
        """End a callback (nothing to release)."""


class GroupExecutor(SingleThreadedExecutor):
    """
    A SingleThreadedExecutor that waits on one callback group of one node only.

    rclpy lets a node belong to one executor (``node.executor``, which also runs
    the action servers' goals); this one is never registered as the node's
    executor: it lists the node in :meth:`get_nodes` and filters its entities by
    group, so its wait set holds the group's entities and its own guard
    conditions, nothing else.

    Parameters
    ----------
    node : rclpy.node.Node
        The node (already added to its own executor, or about to be).
    group : rclpy.callback_groups.CallbackGroup
        The group this executor serves.

    """

    def __init__(self, node, group):
        super().__init__(context=node.context)
        self._node = node
        self._group = group

    def get_nodes(self):
        """Return the one node whose group this executor serves."""
        return [self._node]

    def can_execute(self, entity):
        """Whether ``entity`` belongs to the served group and is ready to run."""
        return entity.callback_group is self._group and super().can_execute(entity)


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
    callback_group : rclpy.callback_groups.CallbackGroup, optional
        Group of the wake-up guard condition (that of a :class:`GroupExecutor`);
        a :class:`ThreadCallbackGroup` is bound to the spinning thread.

    """

    def __init__(self, executor, node, name='spinner', period=0.5, callback_group=None):
        self._executor = executor
        self._node = node
        self._context = node.context
        self._period = period
        self._stop = threading.Event()
        self._wakeup = node.create_guard_condition(lambda: None, callback_group=callback_group)
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        if isinstance(callback_group, ThreadCallbackGroup):
            callback_group.bind(self._thread)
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
