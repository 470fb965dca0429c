"""One progress scale over successive simulations, and stopping between them."""

import pytest
from qeelgs_ros.validation import Stopped
from qeelgs_ros.validation.progress import stop_requested, Tracker


def test_tracker_maps_parts_by_cost_and_holds_the_primary_estimate():
    calls = []
    tracker = Tracker(lambda *args: calls.append(args), total=4.0)
    first = tracker.simulation(1.0)
    first(0.5, 0.9, 0.01)
    first(1.0, 0.91, 0.005)
    tracker.advance(1.0)
    second = tracker.simulation(3.0, primary=False)
    second(1.0 / 3.0, 0.7, 0.02)
    second(1.0, 0.69, 0.01)
    tracker.advance(3.0)
    assert [call[0] for call in calls] == [0.125, 0.25, 0.5, 1.0]
    # The secondary simulation shows the primary's last estimate.
    assert calls[2][1:] == calls[3][1:] == (0.91, 0.005)
    assert tracker.held == (0.91, 0.005)


def test_secondary_shows_its_own_estimate_before_any_primary():
    calls = []
    tracker = Tracker(lambda *args: calls.append(args), total=1.0)
    tracker.simulation(1.0, primary=False)(1.0, 0.4, 0.1)
    assert calls == [(1.0, 0.4, 0.1)]


def test_untracked_and_stop():
    tracker = Tracker(None, total=0.0)
    assert tracker.simulation(1.0) is None
    assert tracker.total == 1.0  # a zero total is not divided by
    stop_requested(None)
    stop_requested(lambda: False)
    with pytest.raises(Stopped) as info:
        stop_requested(lambda: True)
    assert info.value.partial is None
