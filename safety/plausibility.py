"""Plausibility of navigation's inputs: a fault reason, or None if plausible.

The PLC re-checks every command before the limiter sees it: NaN, inf, a
wrong type or a value outside the widest envelope the machine allows is a
fault (never forwarded, never clamped into something plausible-looking).
The reasons are short strings meant for status and logs.
"""

from __future__ import annotations

import math
import numbers

from safety.params import Limits

RANGE_TOLERANCE = 1e-9  # float noise from unit conversions upstream
HEARTBEAT_MODULO = 2**32  # OPC-UA UInt32


def _number_fault(name: str, value: object) -> str | None:
    """Reason why ``value`` is not a finite real number, or None."""
    kind = type(value)
    if kind is float:
        if value != value:
            return f"{name} is nan"
        if value in (math.inf, -math.inf):
            return f"{name} is {value}"
        return None
    if kind is int:
        return None
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        return f"{name} is not a number ({kind.__name__})"
    try:
        as_float = float(value)
    except (TypeError, ValueError, OverflowError):
        return f"{name} is not a number ({kind.__name__})"
    if as_float != as_float:
        return f"{name} is nan"
    if as_float in (math.inf, -math.inf):
        return f"{name} is {as_float}"
    return None


def check_nav_command(linear_mps: object, angular_radps: object, limits: Limits) -> str | None:
    """None if (V, omega) is plausible; else the first fault found.

    The envelope is ``limits.drum_off`` (the widest set): forward up to
    max_linear_mps, reverse down to -max_reverse_mps, |omega| up to
    max_angular_radps, each with a tolerance of 1e-9. The drum-on limits are
    the limiter's job, not a fault: navigation may ask for speed the moment
    before the drum is switched on.
    """
    reason = _number_fault("linear_mps", linear_mps)
    if reason is not None:
        return reason
    reason = _number_fault("angular_radps", angular_radps)
    if reason is not None:
        return reason
    env = limits.drum_off
    if not (
        -env.max_reverse_mps - RANGE_TOLERANCE
        <= linear_mps  # type: ignore[operator]
        <= env.max_linear_mps + RANGE_TOLERANCE
    ):
        return "linear_mps out of range"
    w_max = env.max_angular_radps + RANGE_TOLERANCE
    if not -w_max <= angular_radps <= w_max:  # type: ignore[operator]
        return "angular_radps out of range"
    return None


def check_heartbeat(value: object) -> str | None:
    """None if ``value`` is an integer heartbeat in [0, 2**32); else the reason."""
    if type(value) is not int:
        if isinstance(value, bool) or not isinstance(value, numbers.Integral):
            return f"heartbeat is not an integer ({type(value).__name__})"
        value = int(value)
    if not 0 <= value < HEARTBEAT_MODULO:
        return "heartbeat out of range"
    return None
