"""The sensor clock filter: offset, drift, wraps and jumps."""

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from sensing.sensor_clock import SensorClock


def _feed(clock, sensor, received):
    est = None
    for s, r in zip(sensor, received, strict=True):
        est = clock.update(float(s), float(r))
    return est


@settings(max_examples=10, deadline=None)
@given(
    offset=st.floats(-1e6, 1e6),
    drift_ppm=st.floats(-200, 200),
    latency=st.floats(0.0, 0.05),
    seed=st.integers(0, 1000),
)
def test_offset_and_drift_are_found_under_jittered_latency(offset, drift_ppm, latency, seed):
    """A sensor clock with a constant offset and drift, read through a link that adds a
    fixed latency plus up to 20 ms of jitter: the estimated offset is the latency's
    floor within 2 ms and the drift within 50 ppm, and the clock is trusted."""
    rng = np.random.default_rng(seed)
    sensor = np.arange(3000) * 0.1  # 10 Hz for 5 min, a sample kept every second
    received = sensor * (1 + drift_ppm * 1e-6) + offset + latency + rng.uniform(0, 0.02, 3000)
    est = _feed(SensorClock(window=300, spacing_s=1.0), sensor, received)
    expected = offset + latency + sensor[-1] * drift_ppm * 1e-6
    assert est.trusted and est.jumps == 0
    assert abs(est.offset_s - expected) < 2e-3
    assert abs(est.drift_ppm - drift_ppm) < 50


def test_a_counter_that_wraps_is_unwrapped():
    """Microseconds past the hour wrap at 3600 s: no jump, the offset stays."""
    clock = SensorClock(wrap_s=3600.0)
    t = np.arange(3590.0, 3610.0, 0.1)
    est = _feed(clock, t % 3600.0, t + 5.0)
    assert est.trusted and est.jumps == 0 and abs(est.offset_s - 5.0) < 1e-6
    assert abs(clock.to_receive_time(9.95) - (3609.95 + 5.0)) < 1e-6


def test_a_jump_is_flagged_and_trusted_again_once_it_settles():
    """The sensor's clock steps by 2 s: flagged at once, not trusted, a new relation
    after ``settle`` agreeing samples; one outlier alone does not move it."""
    clock = SensorClock(settle=5)
    t = np.arange(0.0, 10.0, 0.1)
    _feed(clock, t, t + 1.0)
    est = clock.update(10.0, 10.0 + 1.0 + 0.5)  # one late sample: flagged
    assert not est.trusted and est.jumps == 1
    est = clock.update(10.1, 10.1 + 1.0)  # back on the old relation
    assert est.trusted and abs(est.offset_s - 1.0) < 1e-6
    for k in range(5):
        est = clock.update(20.0 + k * 0.1, 20.0 + k * 0.1 - 1.0)  # stepped by 2 s
    assert est.jumps == 2 and est.trusted and abs(est.offset_s + 1.0) < 1e-6


def test_a_non_finite_time_is_not_trusted():
    clock = SensorClock()
    _feed(clock, np.arange(10.0), np.arange(10.0))
    assert not clock.update(math.nan, 11.0).trusted
