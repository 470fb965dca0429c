"""
Spinning executors: in a background thread (:class:`Spinner`) or in this one (:func:`spin`).

:class:`GroupExecutor` serves one callback group of a node whose other
entities another executor serves (the node's services of the scalar queries).
:class:`DeadlineGate` keeps such an executor's callbacks clear of the command
stream's deadlines: the stream's thread then finds the GIL free when a
command is due.
"""

import contextlib
import sys
import threading
import time

from rclpy.callback_groups import CallbackGroup
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

#: What rclpy raises when an entity or the context is gone.
GONE = (_rclpy.RCLError, _rclpy.InvalidHandle)

__all__ = ['DeadlineGate', 'GONE', 'GroupExecutor', 'QUERY_LEAD', 'Spinner',
           'STREAM_SWITCH_INTERVAL', 'ThreadCallbackGroup', 'spin']

#: Callbacks behind a :class:`DeadlineGate` do not start within this long [s] before a
#: command is due (at most a quarter step): a cached query takes well under a millisecond,
#: and a loaded machine may stop it for about as long again.
QUERY_LEAD = 0.002
#: GIL switch interval [s] while a command stream runs (CPython's default is 5 ms): a thread
#: whose wait has ended takes the GIL from a computing thread within about this long.
STREAM_SWITCH_INTERVAL = 0.0005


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


class DeadlineGate:
    """
    A gate a command stream closes around each deadline; other callbacks wait at it.

    The stream announces each command (:meth:`expect`: due at a monotonic time,
    the gate closed from ``lead`` before it) and reopens the gate once the
    command is out (:meth:`passed`).  A thread that would start a callback
    calls :meth:`wait_clear` first: inside the closed window it waits (without
    the GIL) until the command is out, or ``hold`` after its due time (the
    stream skips a command that late).  So no query is starting its computation
    when a command is due, and the stream's thread gets the GIL at once.

    While a stream runs (:meth:`streaming`) the process's GIL switch interval
    is :data:`STREAM_SWITCH_INTERVAL`, for a callback already running at a
    deadline (the previous interval is restored when the last stream ends).
    """

    def __init__(self):
        self._changed = threading.Condition()
        self._due = None
        self._lead = self._hold = 0

    def expect(self, due_ns, lead_ns, hold_ns):
        """Close the gate from ``lead_ns`` before ``due_ns`` (``time.monotonic_ns``)."""
        with self._changed:
            self._due, self._lead, self._hold = due_ns, lead_ns, hold_ns

    def passed(self):
        """Open the gate: the command is out (or skipped), or the stream has ended."""
        with self._changed:
            if self._due is not None:
                self._due = None
                self._changed.notify_all()

    def wait_clear(self):
        """Return when no command is due within the gate's lead (waiting if one is)."""
        with self._changed:
            while self._due is not None:
                now = time.monotonic_ns()
                if now < self._due - self._lead or now >= self._due + self._hold:
                    return
                self._changed.wait((self._due + self._hold - now) * 1e-9)

    @contextlib.contextmanager
    def streaming(self):
        """Enclose one stream: the lower switch interval, and an open gate at its end."""
        _SWITCH_INTERVAL.lower()
        try:
            yield self
        finally:
            self.passed()
            _SWITCH_INTERVAL.restore()


class _SwitchInterval:
    """The process's GIL switch interval: lowered while any stream runs, then restored."""

    def __init__(self):
        self._lock = threading.Lock()
        self._streams = 0
        self._saved = None

    def lower(self):
        with self._lock:
            if self._streams == 0:
                self._saved = sys.getswitchinterval()
                sys.setswitchinterval(min(self._saved, STREAM_SWITCH_INTERVAL))
            self._streams += 1

    def restore(self):
        with self._lock:
            self._streams -= 1
            if self._streams == 0:
                sys.setswitchinterval(self._saved)


_SWITCH_INTERVAL = _SwitchInterval()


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
    gate : DeadlineGate, optional
        Each callback waits at it before it starts (none: callbacks start at once).

    """

    def __init__(self, node, group, gate=None):
        super().__init__(context=node.context)
        self._node = node
        self._group = group
        self._gate = gate

    def get_nodes(self):
        """Return the one node whose group this executor serves."""
        return [self._node]

    def can_execute(self, entity):
        """Whether ``entity`` belongs to the served group and is ready to run."""
        return entity.callback_group is self._group and super().can_execute(entity)

    def wait_for_ready_callbacks(self, *args, **kwargs):
        """Return the next ready callback, once the gate is clear (see :class:`DeadlineGate`)."""
        ready = super().wait_for_ready_callbacks(*args, **kwargs)
        if self._gate is not None:
            self._gate.wait_clear()
        return ready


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
