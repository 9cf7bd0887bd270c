"""Input checks at the OPC-UA boundary, before anything reaches the process image.

Each Command variable has one exact type and, for the velocities, the
EURange from the configuration (the drum-off limits, the widest the PLC
ever allows; the PLC program narrows them again). A refused value gets
the OPC-UA status code below and is counted under its reason:

============  =====================  ==========================================
reason        status code            when
============  =====================  ==========================================
type          BadTypeMismatch        wrong variant type, an array, a null value
                                     or a bad StatusCode in the written DataValue
nan           BadOutOfRange          NaN (OPC-UA has no NaN-specific code)
inf           BadOutOfRange          +inf or -inf
range         BadOutOfRange          outside EURange
access        BadUserAccessDenied    Command written by anyone but navigation
not_writable  BadNotWritable         Status, folders, other nodes or attributes
unsupported   BadWriteNotSupported   IndexRange writes
============  =====================  ==========================================

A Write request is applied to the command all or nothing: if any item in it
is refused, its valid Command items are not applied either and get
BadRequestNotAllowed (so a fresh heartbeat never carries a stale velocity).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from asyncua import ua

from safety.params import MotionLimits

REFUSAL_CODES: dict[str, int] = {
    "type": ua.StatusCodes.BadTypeMismatch,
    "nan": ua.StatusCodes.BadOutOfRange,
    "inf": ua.StatusCodes.BadOutOfRange,
    "range": ua.StatusCodes.BadOutOfRange,
    "access": ua.StatusCodes.BadUserAccessDenied,
    "not_writable": ua.StatusCodes.BadNotWritable,
    "unsupported": ua.StatusCodes.BadWriteNotSupported,
}
SIBLING_CODE = ua.StatusCodes.BadRequestNotAllowed
UINT32_MAX = 0xFFFF_FFFF


@dataclass(frozen=True)
class CommandField:
    """One writable Command variable: the image field it feeds and its contract."""

    field: str  # attribute of plc.image.NavCommand
    browse_name: str
    variant: ua.VariantType
    low: float | None = None
    high: float | None = None


def command_fields(limits: MotionLimits) -> tuple[CommandField, ...]:
    """The Command variables, in the order navigation writes them (heartbeat last)."""
    return (
        CommandField(
            "linear_mps",
            "LinearVelocity",
            ua.VariantType.Double,
            -limits.max_reverse_mps,
            limits.max_linear_mps,
        ),
        CommandField(
            "angular_radps",
            "AngularVelocity",
            ua.VariantType.Double,
            -limits.max_angular_radps,
            limits.max_angular_radps,
        ),
        CommandField("drum_request", "DrumRequest", ua.VariantType.Boolean),
        CommandField("heartbeat", "Heartbeat", ua.VariantType.UInt32),
    )


def check_value(spec: CommandField, dv: ua.DataValue) -> tuple[str | None, object]:
    """(reason, value): reason None means the value may go to the image.

    Cheap on purpose: it runs on the server thread for every write and must
    not hold the GIL long enough to delay the scan.
    """
    if dv.StatusCode is not None and not dv.StatusCode.is_good():
        return "type", None
    var = dv.Value
    if var is None or var.VariantType != spec.variant or var.is_array:
        return "type", None
    x = var.Value
    if spec.variant == ua.VariantType.Double:
        if type(x) is not float:
            return "type", None
        if x != x:
            return "nan", None
        if math.isinf(x):
            return "inf", None
        if not (spec.low <= x <= spec.high):  # type: ignore[operator]
            return "range", None
        return None, x
    if spec.variant == ua.VariantType.Boolean:
        return (None, x) if type(x) is bool else ("type", None)
    if type(x) is not int or not (0 <= x <= UINT32_MAX):
        return "type", None
    return None, x
