"""
Fence goals: know that a command stream holds everything published before a point.

A subscription that already sees the node's publisher in the graph can still
miss the first messages: the node's writer matches the new reader on its own
schedule, later on a loaded machine.  One reliable writer delivers in order, so
once a fence goal's first message has arrived, everything the node published
before it has arrived too.  :func:`prime` runs one fence through a fresh
subscription (and waits for the fence's own end), so a test starts from an
empty stream that the writer is known to reach.
"""

from typing import Callable, NamedTuple

from qeelgs_interfaces.action import ExecutePlan
from qeelgs_ros.engine import Solver
from qeelgs_ros.params import load_model
from support.ros_harness import Collector

__all__ = ['FENCE', 'Stream', 'before_fence', 'command_stream', 'fence_command', 'prime']

#: A goal whose first command differs from every command of the goals under test; long
#: enough (200 steps or more) to be cancelled before it ends on a loaded machine.
FENCE = ExecutePlan.Goal(p1=0.8, p0=0.7, horizon=20.0)


class Stream(NamedTuple):
    """One collected topic and how to recognise a fence on it."""

    collector: Collector
    #: True for the fence's first message.
    starts: Callable
    #: True for the last message a cancelled fence sends (its final command).
    ends: Callable


def fence_command(params_file):
    """Return the fence's first command (a list) on the model of ``params_file``."""
    plan = Solver(load_model(params_file)).plan(p1=FENCE.p1, p0=FENCE.p0, horizon=FENCE.horizon)
    return list(plan.u[0])


def command_stream(collector, first):
    """Return the :class:`Stream` of ``~/control_command`` (final command ``zero``)."""
    return Stream(collector, lambda msg: list(msg.data) == first,
                  lambda msg: not any(msg.data))


def _first(stream, messages):
    return next((k for k, msg in enumerate(messages) if stream.starts(msg)), None)


def before_fence(client, streams, action='execute_plan'):
    """
    Send a fence goal; return, per stream, the messages received before its first one.

    The fence is cancelled once every stream has its first message.
    """
    handle = client.send_goal(ExecutePlan, action, FENCE)
    try:
        for stream in streams:
            assert stream.collector.wait_for(lambda ms, s=stream: _first(s, ms) is not None)
    finally:
        client.cancel(handle)
        client.result(handle)
    received = [stream.collector.snapshot() for stream in streams]
    return [messages[:_first(stream, messages)] for stream, messages in zip(streams, received)]


def prime(client, streams, action='execute_plan'):
    """Run a fence through ``streams``, wait for its end on each, then empty them."""
    before_fence(client, streams, action)
    for stream in streams:
        assert stream.collector.wait_for(
            lambda ms, s=stream: len(ms) > _first(s, ms) + 1 and s.ends(ms[-1]))
        stream.collector.clear()
