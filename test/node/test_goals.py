"""Goal bookkeeping without a running node: preemption, cancel, the stop-reason table."""

import threading

from qeelgs_ros.node.goals import GoalSlot, stop_outcome, STOP_OUTCOMES, terminate
from rclpy.action import CancelResponse


class _GoalId:
    def __init__(self, number):
        self.uuid = bytes([number] * 16)


class _Handle:
    """The parts of a ServerGoalHandle the slot and :func:`terminate` use."""

    def __init__(self, number, cancel_requested=False):
        self.goal_id = _GoalId(number)
        self.executed = threading.Event()
        self.is_cancel_requested = cancel_requested
        self.is_active = True
        self.ended = None

    def execute(self):
        self.executed.set()

    def _end(self, how):
        self.ended, self.is_active = how, False

    def succeed(self):
        self._end('succeed')

    def abort(self):
        self._end('abort')

    def canceled(self):
        self._end('canceled')


class _Logger:
    def __init__(self):
        self.lines = []

    def debug(self, text):
        self.lines.append(text)


def test_a_newer_goal_preempts_the_running_one():
    slot = GoalSlot()
    first, second = _Handle(1), _Handle(2)
    slot.accept(first)
    assert first.executed.is_set() and slot.busy
    slot.accept(second)
    assert slot.run_of(first).stop_reason == 'preempted' and slot.run_of(first).wake.is_set()
    assert slot.run_of(second).stop_reason is None
    slot.release(first)
    assert slot.busy  # the newer goal is still active
    slot.release(second)
    assert not slot.busy


def test_cancel_is_accepted_and_the_first_reason_wins():
    slot = GoalSlot()
    handle = _Handle(3)
    slot.accept(handle)
    assert slot.cancel(handle) == CancelResponse.ACCEPT
    slot.stop_all('shutdown')
    assert slot.run_of(handle).stop_reason == 'canceled'
    # A goal the slot does not know gets a fresh stop flag.
    assert slot.run_of(_Handle(4)).stop_reason is None


def test_every_stop_reason_has_one_terminal_state_and_message():
    assert stop_outcome('canceled') == ('canceled', 'canceled')
    assert stop_outcome('preempted') == ('abort', 'preempted by a newer goal')
    assert stop_outcome('shutdown') == ('abort', 'node shutting down')
    assert stop_outcome('internal error: X') == ('abort', 'internal error: X')
    assert {how for how, _ in STOP_OUTCOMES.values()} <= {'canceled', 'abort'}


def test_terminate_cancels_only_a_goal_marked_canceling():
    logger = _Logger()
    marked = _Handle(5, cancel_requested=True)
    terminate(marked, 'canceled', logger)
    assert marked.ended == 'canceled'
    unmarked = _Handle(6)
    unmarked.is_active = True
    terminate(unmarked, 'succeed', logger)
    assert unmarked.ended == 'succeed'
    finished = _Handle(7)
    finished.is_active = False
    terminate(finished, 'abort', logger)
    assert finished.ended is None
