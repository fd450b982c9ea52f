"""Rate statistics of `kin hz` (pure, no ROS)."""

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from kin_bringup.rate import RateMonitor, RateStats, format_stats


def feed(mon: RateMonitor, times):
    for t in times:
        mon.tick(t)
    return mon


def test_constant_rate():
    s = feed(RateMonitor(10), [k * 0.1 for k in range(50)]).stats()
    assert s.rate == pytest.approx(10.0)
    assert s.min_s == pytest.approx(0.1) and s.max_s == pytest.approx(0.1)
    assert s.std_s == pytest.approx(0.0, abs=1e-12)
    assert s.window == 11  # 10 periods = 11 messages, as ros2 topic hz counts


def test_no_stats_before_two_messages():
    mon = RateMonitor(5)
    assert mon.stats() is None
    mon.tick(1.0)
    assert mon.stats() is None
    mon.tick(1.5)
    assert mon.stats().rate == pytest.approx(2.0)


def test_window_keeps_only_the_latest_periods():
    # 5 slow periods then 3 fast ones: a window of 3 sees only the fast ones.
    times = [0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 5.1, 5.2, 5.3]
    s = feed(RateMonitor(3), times).stats()
    assert s.rate == pytest.approx(10.0)
    assert s.max_s == pytest.approx(0.1)


def test_min_max_std_of_periods():
    s = feed(RateMonitor(10), [0.0, 0.1, 0.3, 0.4]).stats()  # periods 0.1, 0.2, 0.1
    mean = 0.4 / 3
    assert s.rate == pytest.approx(1 / mean)
    assert (s.min_s, s.max_s) == (pytest.approx(0.1), pytest.approx(0.2))
    assert s.std_s == pytest.approx(math.sqrt(((0.1 - mean) ** 2 * 2 + (0.2 - mean) ** 2) / 3))


def test_new_stats_only_when_something_arrived():
    mon = feed(RateMonitor(10), [0.0, 0.5, 1.0])
    assert mon.new_stats() is not None
    assert mon.new_stats() is None  # nothing new: hz prints nothing
    mon.tick(1.5)
    assert mon.new_stats() is not None


def test_clock_jumping_back_restarts_the_window():
    mon = feed(RateMonitor(10), [10.0, 11.0, 12.0])
    mon.tick(0.0)  # e.g. a simulation clock reset
    assert mon.stats() is None
    mon.tick(0.25)
    assert mon.stats().rate == pytest.approx(4.0)


def test_all_arrivals_at_one_instant_have_no_rate():
    assert feed(RateMonitor(10), [1.0, 1.0, 1.0]).stats() is None


def test_bad_window():
    with pytest.raises(ValueError, match="window"):
        RateMonitor(0)


def test_format_like_ros2_topic_hz():
    text = format_stats(RateStats(rate=12.3454, min_s=0.0801, max_s=0.0819, std_s=0.0005, window=10))
    assert text == "average rate: 12.345\n\tmin: 0.080s max: 0.082s std dev: 0.00050s window: 10"


@given(st.lists(st.floats(min_value=1e-3, max_value=10.0), min_size=1, max_size=60),
       st.integers(min_value=1, max_value=30))
def test_rate_is_inverse_mean_period_of_the_window(periods, window):
    times, t = [0.0], 0.0
    for p in periods:
        t += p
        times.append(t)
    s = feed(RateMonitor(window), times).stats()
    kept = [b - a for a, b in zip(times, times[1:], strict=False)][-window:]
    assert s.window == len(kept) + 1
    assert s.rate == pytest.approx(len(kept) / sum(kept), rel=1e-9)
    assert s.min_s <= 1 / s.rate * (1 + 1e-9) and s.max_s >= 1 / s.rate * (1 - 1e-9)
    assert s.std_s >= 0
