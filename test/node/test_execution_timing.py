"""The deadline gate of the command stream and its GIL switch interval, without a node."""

import sys
import threading
import time

import pytest

from qeelgs_ros.node.spinning import DeadlineGate, STREAM_SWITCH_INTERVAL

TIMEOUT = 10.0
SECOND = 10 ** 9


def waiter(gate):
    """Start a thread that waits at ``gate``; return the event it sets once through."""
    through = threading.Event()

    def wait():
        gate.wait_clear()
        through.set()
    threading.Thread(target=wait, daemon=True).start()
    return through


def test_an_open_gate_lets_callbacks_start_at_once():
    gate = DeadlineGate()
    assert waiter(gate).wait(TIMEOUT)  # nothing expected
    gate.expect(time.monotonic_ns() + 60 * SECOND, SECOND, SECOND)
    assert waiter(gate).wait(TIMEOUT)  # the command is due long after the lead


def test_a_closed_gate_holds_callbacks_until_the_command_is_out():
    gate = DeadlineGate()
    gate.expect(time.monotonic_ns() + 30 * SECOND, 60 * SECOND, 60 * SECOND)
    through = waiter(gate)
    assert not through.wait(0.2)
    gate.passed()
    assert through.wait(TIMEOUT)


def test_a_closed_gate_opens_by_itself_after_the_hold():
    gate = DeadlineGate()
    gate.expect(time.monotonic_ns(), SECOND, SECOND // 10)  # the stream never says passed
    assert waiter(gate).wait(TIMEOUT)
    gate.expect(time.monotonic_ns() - SECOND, SECOND, SECOND // 2)  # past the hold already
    assert waiter(gate).wait(TIMEOUT)


def test_streams_lower_the_switch_interval_until_the_last_one_ends():
    default = sys.getswitchinterval()
    assert default > STREAM_SWITCH_INTERVAL
    first, second = DeadlineGate(), DeadlineGate()
    with first.streaming() as gate:
        assert gate is first
        assert sys.getswitchinterval() == pytest.approx(STREAM_SWITCH_INTERVAL)
        with second.streaming():
            assert sys.getswitchinterval() == pytest.approx(STREAM_SWITCH_INTERVAL)
        assert sys.getswitchinterval() == pytest.approx(STREAM_SWITCH_INTERVAL)
    assert sys.getswitchinterval() == default


def test_the_end_of_a_stream_opens_its_gate():
    gate = DeadlineGate()
    try:
        with gate.streaming():
            gate.expect(time.monotonic_ns() + 30 * SECOND, 60 * SECOND, 60 * SECOND)
            through = waiter(gate)
            assert not through.wait(0.2)
            raise RuntimeError('the stream fails')
    except RuntimeError:
        pass
    assert through.wait(TIMEOUT)
