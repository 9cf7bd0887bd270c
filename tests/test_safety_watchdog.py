"""Navigation heartbeat watchdog and message freshness, on a virtual clock."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from safety.watchdog import FreshnessMonitor, HeartbeatWatchdog

TIMEOUT = 0.2


def test_starts_dead_and_first_value_is_only_a_baseline():
    wd = HeartbeatWatchdog(TIMEOUT)
    assert not wd.update(None, 0.0)
    assert not wd.update(7, 0.01)  # a navigation frozen at 7 since before start
    assert not wd.update(7, 0.02)
    assert wd.last_change_s is None
    assert wd.update(8, 0.03)
    assert wd.last_change_s == 0.03


def test_constant_counter_dies_after_timeout():
    wd = HeartbeatWatchdog(0.25)  # binary-exact times below
    wd.update(0, 0.0)
    assert wd.update(1, 1.0)
    assert wd.update(1, 1.24)
    assert not wd.update(1, 1.25)  # "within" the timeout: exactly at it is dead
    assert not wd.update(1, 5.0)
    assert wd.update(2, 5.01)  # resumes on the next change


def test_missing_value_is_not_a_change():
    wd = HeartbeatWatchdog(TIMEOUT)
    wd.update(0, 0.0)
    assert wd.update(1, 0.1)
    assert wd.update(None, 0.2)
    assert not wd.update(None, 0.31)
    assert not wd.update(1, 0.32)  # same value as before the gap


def test_counter_wrap_is_a_change():
    wd = HeartbeatWatchdog(TIMEOUT)
    wd.update(2**32 - 1, 0.0)
    assert wd.update(0, 0.01)


def test_any_different_value_counts_even_backwards():
    # The contract is "the counter changed", not "it incremented": navigation
    # restarting from 0 is alive (its link is re-armed by the operator anyway).
    wd = HeartbeatWatchdog(TIMEOUT)
    wd.update(50, 0.0)
    assert wd.update(3, 0.05)


def test_reset_forgets_the_baseline():
    wd = HeartbeatWatchdog(TIMEOUT)
    wd.update(0, 0.0)
    assert wd.update(1, 0.01)
    wd.reset()
    assert not wd.update(1, 0.02)
    assert not wd.update(1, 0.03)
    assert wd.update(2, 0.04)


def test_clock_going_backwards_is_dead_until_the_next_change():
    wd = HeartbeatWatchdog(TIMEOUT)
    wd.update(0, 100.0)
    assert wd.update(1, 100.01)
    assert not wd.update(1, 50.0)
    assert not wd.update(1, math.nan)
    assert wd.update(2, 50.01)


@pytest.mark.parametrize("bad", [0.0, -0.1, math.nan, math.inf, "0.2"])
def test_timeout_must_be_positive_and_finite(bad):
    with pytest.raises(ValueError, match="timeout_s"):
        HeartbeatWatchdog(bad)
    with pytest.raises(ValueError, match="timeout_s"):
        FreshnessMonitor(bad)


events = st.lists(
    st.tuples(
        st.floats(min_value=0.0, max_value=0.5),  # time since the previous scan
        st.one_of(st.none(), st.integers(0, 3)),  # counter seen this scan
    ),
    max_size=80,
)


@given(st.floats(0.01, 1.0), events)
@settings(max_examples=400)
def test_alive_exactly_while_changes_come_faster_than_timeout(timeout, scans):
    """The watchdog says alive at a scan iff the counter was seen to change
    (from one value to another, the first value being only a baseline) at
    some scan no more than `timeout` ago, strictly less."""
    wd = HeartbeatWatchdog(timeout)
    now, last_value, change_times = 0.0, None, []
    for dt, counter in scans:
        now += dt
        if counter is not None:
            if last_value is not None and counter != last_value:
                change_times.append(now)
            last_value = counter
        expected = any(0.0 <= now - t < timeout for t in change_times)
        assert wd.update(counter, now) is expected


@given(
    st.floats(0.05, 0.5),  # watchdog timeout
    st.floats(0.001, 0.05),  # scan period
    st.floats(0.001, 1.0),  # heartbeat period
    st.integers(20, 200),
)
@settings(max_examples=200)
def test_periodic_heartbeat(timeout, scan_s, beat_s, n_scans):
    """A heartbeat that the scan sees change at intervals shorter than the
    timeout keeps the watchdog alive in every scan after the first change; one
    seen change further apart than the timeout makes it dead at least once."""
    wd = HeartbeatWatchdog(timeout)
    seen_changes, results = [], []
    for i in range(n_scans):
        now = i * scan_s
        counter = int(now / beat_s)
        alive = wd.update(counter, now)
        if i and counter != int((i - 1) * scan_s / beat_s):
            seen_changes.append(now)
        if seen_changes:
            results.append((now, alive))
    if len(seen_changes) < 2:
        return
    gaps = [b - a for a, b in zip(seen_changes, seen_changes[1:], strict=False)]
    tail = n_scans * scan_s - scan_s - seen_changes[-1]
    if max(gaps) < timeout - 1e-9 and tail < timeout - 1e-9:
        assert all(alive for _, alive in results)
    if max(gaps) > timeout + scan_s + 1e-6:
        assert not all(alive for _, alive in results)


def test_freshness():
    mon = FreshnessMonitor(0.125)  # binary-exact times below
    assert not mon.fresh(None, 5.0)
    assert mon.fresh(4.95, 5.0)
    assert not mon.fresh(4.875, 5.0)  # exactly timeout old: stale
    assert not mon.fresh(1.0, 5.0)
    assert mon.fresh(5.001, 5.0)  # stamped by the gateway as the scan began
    assert not mon.fresh(math.nan, 5.0)
    assert not mon.fresh(4.99, math.nan)


@given(
    st.floats(0.001, 10.0),
    st.one_of(st.none(), st.floats(-1e6, 1e6)),
    st.floats(-1e6, 1e6),
)
@settings(max_examples=300)
def test_freshness_is_age_below_timeout(timeout, received, now):
    """A message is fresh iff it was received and its age is below the
    timeout; never received is never fresh."""
    fresh = FreshnessMonitor(timeout).fresh(received, now)
    assert fresh is (received is not None and now - received < timeout)
