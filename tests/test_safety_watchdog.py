"""Navigation command-age watchdog and message freshness, on a virtual clock."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from safety.watchdog import CommandWatchdog, FreshnessMonitor
from tests.safety_budget import examples

TIMEOUT = 0.2


def test_dead_until_a_command_was_accepted():
    wd = CommandWatchdog(0.25)  # binary-exact times below
    assert not wd.update(0, None, 0.0)
    assert wd.command_s is None
    assert wd.update(1, 1.0, 1.0)
    assert wd.command_s == 1.0


@pytest.mark.hazard("H6")
def test_the_last_command_dies_timeout_after_it_was_accepted():
    wd = CommandWatchdog(0.25)
    assert wd.update(1, 1.0, 1.0)
    assert wd.update(1, 1.0, 1.24)
    assert not wd.update(1, 1.0, 1.25)  # "within" the timeout: exactly at it is dead
    assert not wd.update(1, 1.0, 5.0)
    assert wd.update(2, 5.0, 5.01)  # a new command: alive again


def test_a_command_that_waited_counts_from_its_acceptance():
    """A command accepted long before the scan saw it (a stalled scan, another
    process) is as old as its stamp: an old command never looks fresh."""
    wd = CommandWatchdog(TIMEOUT)
    assert not wd.update(7, 10.0, 10.5)
    assert wd.command_s == 10.0


def test_a_stamp_after_the_scan_counts_from_the_scan():
    """A command stamped after the scan began (or by a clock that runs ahead)
    is no younger than the scan that first saw it."""
    wd = CommandWatchdog(0.25)
    assert wd.update(1, 100.0, 1.0)
    assert wd.command_s == 1.0
    assert wd.update(1, 100.0, 1.24)
    assert not wd.update(1, 100.0, 1.25)


@pytest.mark.hazard("H6")
def test_only_a_new_sequence_or_stamp_is_a_new_command():
    wd = CommandWatchdog(0.25)
    assert wd.update(3, 0.0, 0.0)
    assert not wd.update(3, 0.0, 0.5)  # the same command seen again
    assert wd.update(3, 0.5, 0.5)  # a new acceptance (a new authority may reuse numbers)
    assert wd.update(4, 0.5, 0.625)


@pytest.mark.hazard("H6")
def test_nan_stamps_and_clocks_going_backwards_are_dead():
    wd = CommandWatchdog(TIMEOUT)
    assert not wd.update(1, math.nan, 0.0)
    assert wd.update(2, 100.0, 100.01)
    assert not wd.update(2, 100.0, 50.0)
    assert not wd.update(2, 100.0, math.nan)
    assert wd.update(3, 50.01, 50.01)


def test_reset_forgets_the_last_command():
    wd = CommandWatchdog(TIMEOUT)
    assert wd.update(1, 0.0, 0.0)
    wd.reset()
    assert wd.command_s is None
    assert wd.update(1, 0.0, 0.01)  # seen again: its age still counts from its stamp
    assert not wd.update(1, 0.0, 0.3)


@pytest.mark.parametrize("bad", [0.0, -0.1, math.nan, math.inf, "0.2"])
def test_timeout_must_be_positive_and_finite(bad):
    with pytest.raises(ValueError, match="timeout_s"):
        CommandWatchdog(bad)
    with pytest.raises(ValueError, match="timeout_s"):
        FreshnessMonitor(bad)


scans = st.lists(
    st.tuples(
        st.floats(min_value=0.0, max_value=0.5),  # time since the previous scan
        st.booleans(),  # a new command was accepted since the previous scan
        st.floats(min_value=-0.2, max_value=0.6),  # how long before the scan it was stamped
    ),
    max_size=80,
)


@pytest.mark.hazard("H6")
@given(st.floats(0.01, 1.0), scans)
@settings(max_examples=examples(4, cap=12_000))
@pytest.mark.safety
def test_alive_exactly_while_the_last_command_is_younger_than_the_timeout(timeout, seq):
    """At every scan the watchdog says alive iff a command was ever accepted and
    the last one's age, counted from the earlier of its stamp and the scan that
    first saw it, is at least 0 and below the timeout."""
    wd = CommandWatchdog(timeout)
    now, sequence, accepted, since = 0.0, 0, None, None
    for dt, new, lead in seq:
        now += dt
        if new:
            sequence += 1
            accepted = now - lead
            since = min(accepted, now)
        expected = since is not None and 0.0 <= now - since < timeout
        assert wd.update(sequence, accepted, now) is expected


@given(
    st.floats(0.05, 0.5),  # watchdog timeout
    st.floats(0.001, 0.05),  # scan period
    st.floats(0.001, 1.0),  # command period
    st.integers(20, 200),
)
@settings(max_examples=200)
def test_periodic_commands(timeout, scan_s, command_s, n_scans):
    """Commands accepted at intervals shorter than the timeout keep the
    watchdog alive in every scan after the first; commands further apart than
    the timeout plus a scan make it dead at least once."""
    wd = CommandWatchdog(timeout)
    accepted_times, results = [], []
    for i in range(n_scans):
        now = i * scan_s
        k = int(now / command_s)
        accepted = k * command_s
        if not accepted_times or accepted_times[-1] != accepted:
            accepted_times.append(accepted)
        results.append(wd.update(k, accepted, now))
    if len(accepted_times) < 2:
        return
    gaps = [b - a for a, b in zip(accepted_times, accepted_times[1:], strict=False)]
    tail = (n_scans - 1) * scan_s - accepted_times[-1]
    if max(gaps) < timeout - scan_s - 1e-9 and tail < timeout - 1e-9:
        assert all(results)
    if max(gaps) > timeout + scan_s + 1e-6:
        assert not all(results)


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
@settings(max_examples=examples(3, cap=12_000))
@pytest.mark.safety
def test_freshness_is_age_below_timeout(timeout, received, now):
    """A message is fresh iff it was received and its age is below the
    timeout; never received is never fresh."""
    fresh = FreshnessMonitor(timeout).fresh(received, now)
    assert fresh is (received is not None and now - received < timeout)
