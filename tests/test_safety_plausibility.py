"""Plausibility of navigation's command and heartbeat."""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from safety.params import Limits
from safety.plausibility import RANGE_TOLERANCE, check_heartbeat, check_nav_command
from tests.strategies import valid_limits

DEFAULT = Limits()
OFF = DEFAULT.drum_off


def test_plausible_commands_pass():
    assert check_nav_command(0.0, 0.0, DEFAULT) is None
    assert check_nav_command(OFF.max_linear_mps, OFF.max_angular_radps, DEFAULT) is None
    assert check_nav_command(-OFF.max_reverse_mps, -OFF.max_angular_radps, DEFAULT) is None
    assert check_nav_command(0, 0, DEFAULT) is None  # ints are numbers too


def test_envelope_is_the_drum_off_set():
    # Above the drum-on maximum is the limiter's business, not a fault.
    assert DEFAULT.drum_on.max_linear_mps < 0.9 <= OFF.max_linear_mps
    assert check_nav_command(0.9, 0.0, DEFAULT) is None


def test_tiny_tolerance_for_float_noise():
    assert check_nav_command(OFF.max_linear_mps + 1e-12, 0.0, DEFAULT) is None
    assert check_nav_command(OFF.max_linear_mps + 1e-6, 0.0, DEFAULT) == "linear_mps out of range"


@pytest.mark.parametrize(
    ("linear", "angular", "reason"),
    [
        (math.nan, 0.0, "linear_mps is nan"),
        (0.0, math.nan, "angular_radps is nan"),
        (math.inf, 0.0, "linear_mps is inf"),
        (-math.inf, 0.0, "linear_mps is -inf"),
        (0.0, -math.inf, "angular_radps is -inf"),
        (1e308, 0.0, "linear_mps out of range"),
        (-OFF.max_reverse_mps - 0.01, 0.0, "linear_mps out of range"),
        (0.0, OFF.max_angular_radps + 0.01, "angular_radps out of range"),
        (0.0, -OFF.max_angular_radps - 0.01, "angular_radps out of range"),
        (10**400, 0.0, "linear_mps out of range"),
        ("0.5", 0.0, "linear_mps is not a number (str)"),
        (None, 0.0, "linear_mps is not a number (NoneType)"),
        (True, 0.0, "linear_mps is not a number (bool)"),
        (0.0, [0.1], "angular_radps is not a number (list)"),
        (complex(1, 0), 0.0, "linear_mps is not a number (complex)"),
        (math.nan, "x", "linear_mps is nan"),  # first fault found is reported
    ],
)
@pytest.mark.hazard("H7")
def test_implausible_commands_name_the_fault(linear, angular, reason):
    assert check_nav_command(linear, angular, DEFAULT) == reason


def test_other_real_types():
    assert check_nav_command(np.float32(0.25), np.float64(0.1), DEFAULT) is None
    assert check_nav_command(Fraction(1, 4), 0.0, DEFAULT) is None
    assert check_nav_command(np.float32("nan"), 0.0, DEFAULT) == "linear_mps is nan"
    assert check_nav_command(0.0, np.float64("inf"), DEFAULT) == "angular_radps is inf"


@given(
    st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-(10**20), 10**20)),
    st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-(10**20), 10**20)),
    valid_limits(),
)
@pytest.mark.hazard("H7")
@settings(max_examples=500)
def test_plausible_means_finite_and_inside_the_envelope(v, w, limits):
    """A command passes iff both values are finite and inside the drum-off
    envelope (+1e-9); otherwise the reason names the offending value, a
    non-finite one before one out of range."""
    env = limits.drum_off
    ok = (
        math.isfinite(v)
        and math.isfinite(w)
        and -env.max_reverse_mps - RANGE_TOLERANCE <= v <= env.max_linear_mps + RANGE_TOLERANCE
        and abs(w) <= env.max_angular_radps + RANGE_TOLERANCE
    )
    reason = check_nav_command(v, w, limits)
    if ok:
        assert reason is None
    else:
        assert reason is not None
        if not (math.isfinite(v) and math.isfinite(w)):
            first = "linear_mps" if not math.isfinite(v) else "angular_radps"
        else:
            in_range = -env.max_reverse_mps - RANGE_TOLERANCE <= v
            in_range = in_range and v <= env.max_linear_mps + RANGE_TOLERANCE
            first = "angular_radps" if in_range else "linear_mps"
        assert reason.startswith(first)


@pytest.mark.parametrize("value", [0, 1, 2**32 - 1, np.uint32(7)])
def test_heartbeat_in_range(value):
    assert check_heartbeat(value) is None


@pytest.mark.parametrize(
    ("value", "reason"),
    [
        (-1, "heartbeat out of range"),
        (2**32, "heartbeat out of range"),
        (1.0, "heartbeat is not an integer (float)"),
        (math.nan, "heartbeat is not an integer (float)"),
        (True, "heartbeat is not an integer (bool)"),
        (None, "heartbeat is not an integer (NoneType)"),
        ("3", "heartbeat is not an integer (str)"),
    ],
)
def test_heartbeat_faults(value, reason):
    assert check_heartbeat(value) == reason


@given(st.integers())
@settings(max_examples=200)
def test_heartbeat_range_is_uint32(value):
    """Any Python int passes iff it fits an OPC-UA UInt32."""
    assert (check_heartbeat(value) is None) is (0 <= value < 2**32)
