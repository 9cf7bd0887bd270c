"""IEC 61131-3 standard function blocks, called once per scan.

Each block is a small class with the IEC pin names as attributes (inputs as
given on the last call, outputs as computed) and ``__call__`` returning its
main output, so a program reads like structured text::

    q = ton(IN=x, PT=0.2, now_s=t)      # ton.ET holds the elapsed time

Timers never read a clock: they take the scan's time ``now_s`` (seconds, any
monotonic origin) from the runtime, so a virtual clock drives every test. A
``now_s`` that goes backwards is treated as no time passing (ET never
negative), and an elapsed time within ``TIME_EPS_S`` (1 ns) of PT counts as
PT. ``PT`` may be given at construction and omitted on the call.

The blocks use ``__slots__`` and plain float/bool arithmetic: they run every
10 ms scan and must stay allocation-light.
"""

from __future__ import annotations

import math

__all__ = [
    "CTU",
    "F_TRIG",
    "LIMIT",
    "RAMP",
    "RS",
    "R_TRIG",
    "SR",
    "TOF",
    "TON",
    "TP",
    "CTU_MAX",
    "TIME_EPS_S",
]

CTU_MAX = 32767
"""CTU's CV saturates here (the range of IEC INT)."""

TIME_EPS_S = 1e-9
"""An elapsed time within this of PT counts as PT: scan times are floats on a
grid (t0 + k * period), so 1.2 - 1.0 is 0.19999999999999996; without the
tolerance a 0.2 s timer would fire one scan late."""


def _check_pt(pt: float) -> float:
    if not pt >= 0.0 or pt == math.inf:  # also refuses NaN
        raise ValueError(f"PT must be a finite time >= 0 s, got {pt!r}")
    return float(pt)


class TON:
    """On-delay: Q goes TRUE once IN has been TRUE for PT; ET resets when IN falls."""

    __slots__ = ("IN", "PT", "Q", "ET", "_start_s")

    def __init__(self, PT: float = 0.0) -> None:
        self.IN = False
        self.PT = _check_pt(PT)
        self.Q = False
        self.ET = 0.0
        self._start_s: float | None = None

    def __call__(self, IN: bool, PT: float | None = None, *, now_s: float) -> bool:
        if PT is not None and PT != self.PT:
            self.PT = _check_pt(PT)
        if IN:
            if self._start_s is None:
                self._start_s = now_s
            elapsed = now_s - self._start_s
            if elapsed >= self.PT - TIME_EPS_S:
                self.ET = self.PT
                self.Q = True
            else:
                self.ET = elapsed if elapsed > 0.0 else 0.0
                self.Q = False
        else:
            self._start_s = None
            self.ET = 0.0
            self.Q = False
        self.IN = bool(IN)
        return self.Q


class TOF:
    """Off-delay: Q follows IN up at once and stays TRUE for PT after IN falls.

    ET counts from the falling edge of IN, holds at PT once elapsed, and
    resets to 0 when IN is TRUE again. Q starts FALSE (IN has never been TRUE).
    """

    __slots__ = ("IN", "PT", "Q", "ET", "_start_s")

    def __init__(self, PT: float = 0.0) -> None:
        self.IN = False
        self.PT = _check_pt(PT)
        self.Q = False
        self.ET = 0.0
        self._start_s: float | None = None

    def __call__(self, IN: bool, PT: float | None = None, *, now_s: float) -> bool:
        if PT is not None and PT != self.PT:
            self.PT = _check_pt(PT)
        if IN:
            self._start_s = None
            self.ET = 0.0
            self.Q = True
        elif self.Q:
            if self._start_s is None:  # falling edge of IN while Q is TRUE
                self._start_s = now_s
            elapsed = now_s - self._start_s
            if elapsed >= self.PT - TIME_EPS_S:
                self.ET = self.PT
                self.Q = False
            else:
                self.ET = elapsed if elapsed > 0.0 else 0.0
        self.IN = bool(IN)
        return self.Q


class TP:
    """Pulse: a rising edge of IN gives Q TRUE for exactly PT.

    Not retriggerable: edges of IN during the pulse are ignored. After the
    pulse ET holds at PT while IN is still TRUE and resets to 0 once IN is
    FALSE. A new pulse needs a new rising edge after the pulse ended.
    """

    __slots__ = ("IN", "PT", "Q", "ET", "_start_s")

    def __init__(self, PT: float = 0.0) -> None:
        self.IN = False
        self.PT = _check_pt(PT)
        self.Q = False
        self.ET = 0.0
        self._start_s: float | None = None  # set while the pulse runs

    def __call__(self, IN: bool, PT: float | None = None, *, now_s: float) -> bool:
        if PT is not None and PT != self.PT:
            self.PT = _check_pt(PT)
        rising = IN and not self.IN
        if self._start_s is None and rising:
            self._start_s = now_s
        if self._start_s is not None:
            elapsed = now_s - self._start_s
            if elapsed >= self.PT - TIME_EPS_S:
                self._start_s = None
                self.ET = self.PT
                self.Q = False
            else:
                self.ET = elapsed if elapsed > 0.0 else 0.0
                self.Q = True
        if self._start_s is None and not IN:
            self.ET = 0.0
        self.IN = bool(IN)
        return self.Q


class R_TRIG:
    """Rising edge: Q TRUE for one scan when CLK goes FALSE -> TRUE.

    The memory starts FALSE, so CLK TRUE on the very first scan gives Q TRUE.
    """

    __slots__ = ("CLK", "Q", "_m")

    def __init__(self) -> None:
        self.CLK = False
        self.Q = False
        self._m = False

    def __call__(self, CLK: bool) -> bool:
        clk = bool(CLK)
        self.Q = clk and not self._m
        self._m = clk
        self.CLK = clk
        return self.Q


class F_TRIG:
    """Falling edge: Q TRUE for one scan when CLK goes TRUE -> FALSE.

    IEC 61131-3 ed. 3: the memory starts TRUE, so CLK FALSE on the very first
    scan gives Q TRUE (a signal that starts absent counts as having fallen).
    """

    __slots__ = ("CLK", "Q", "_m")

    def __init__(self) -> None:
        self.CLK = False
        self.Q = False
        self._m = True

    def __call__(self, CLK: bool) -> bool:
        clk = bool(CLK)
        self.Q = self._m and not clk
        self._m = clk
        self.CLK = clk
        return self.Q


class SR:
    """Set-dominant bistable: Q1 := S1 OR (NOT R AND Q1)."""

    __slots__ = ("S1", "R", "Q1")

    def __init__(self) -> None:
        self.S1 = False
        self.R = False
        self.Q1 = False

    def __call__(self, S1: bool, R: bool) -> bool:
        self.S1 = bool(S1)
        self.R = bool(R)
        self.Q1 = self.S1 or (not self.R and self.Q1)
        return self.Q1

    @property
    def Q(self) -> bool:
        return self.Q1


class RS:
    """Reset-dominant bistable: Q1 := NOT R1 AND (S OR Q1)."""

    __slots__ = ("S", "R1", "Q1")

    def __init__(self) -> None:
        self.S = False
        self.R1 = False
        self.Q1 = False

    def __call__(self, S: bool, R1: bool) -> bool:
        self.S = bool(S)
        self.R1 = bool(R1)
        self.Q1 = not self.R1 and (self.S or self.Q1)
        return self.Q1

    @property
    def Q(self) -> bool:
        return self.Q1


class CTU:
    """Up counter: CV counts rising edges of CU; RESET (dominant) clears it.

    Q := CV >= PV. CV saturates at ``CTU_MAX`` (never wraps). CU is an edge
    input (R_EDGE): its memory starts FALSE, so CU TRUE on the first scan
    counts, and it keeps tracking CU while RESET is held, so releasing RESET
    with CU still TRUE does not count.
    """

    __slots__ = ("CU", "RESET", "PV", "Q", "CV", "_m")

    def __init__(self, PV: int = 0) -> None:
        self.CU = False
        self.RESET = False
        self.PV = int(PV)
        self.Q = False
        self.CV = 0
        self._m = False

    def __call__(self, CU: bool, RESET: bool = False, PV: int | None = None) -> bool:
        cu = bool(CU)
        if PV is not None:
            self.PV = int(PV)
        rising = cu and not self._m
        self._m = cu
        if RESET:
            self.CV = 0
        elif rising and self.CV < CTU_MAX:
            self.CV += 1
        self.CU = cu
        self.RESET = bool(RESET)
        self.Q = self.CV >= self.PV
        return self.Q


def LIMIT(MN: float, IN: float, MX: float) -> float:
    """IN clamped to [MN, MX].

    NaN in IN propagates (LIMIT is not a plausibility check: hiding a NaN
    would hide a fault). MN > MX is a programming error and raises.
    """
    if MN > MX:
        raise ValueError(f"LIMIT: MN ({MN}) > MX ({MX})")
    if IN != IN:  # NaN
        return IN
    if IN < MN:
        return MN
    if IN > MX:
        return MX
    return IN


class RAMP:
    """Rate limiter: OUT follows the target at most ``rate_up_per_s`` when
    rising (toward a higher value) and ``rate_down_per_s`` when falling
    (toward a lower value), whatever the sign of OUT.

    The first call initialises OUT to ``initial`` if given at construction,
    else to the first target (no ramp from an arbitrary zero). A non-finite
    target holds OUT where it is (never forwarded). Rates must be finite and
    >= 0 (0 freezes that direction). ``reset(value)`` re-initialises.
    """

    __slots__ = ("OUT", "TARGET", "_last_s", "_initial")

    def __init__(self, initial: float | None = None) -> None:
        if initial is not None and not math.isfinite(initial):
            raise ValueError(f"RAMP initial value must be finite, got {initial!r}")
        self._initial = initial
        self.OUT = 0.0 if initial is None else float(initial)
        self.TARGET = self.OUT
        self._last_s: float | None = None

    def reset(self, value: float | None = None) -> None:
        """Forget the history; the next call initialises as the first one did."""
        if value is not None and not math.isfinite(value):
            raise ValueError(f"RAMP reset value must be finite, got {value!r}")
        self._initial = value
        self._last_s = None
        if value is not None:
            self.OUT = float(value)

    def __call__(
        self, target: float, rate_up_per_s: float, rate_down_per_s: float, now_s: float
    ) -> float:
        if not (0.0 <= rate_up_per_s < math.inf and 0.0 <= rate_down_per_s < math.inf):
            raise ValueError(
                f"RAMP rates must be finite and >= 0, got up={rate_up_per_s!r} "
                f"down={rate_down_per_s!r}"
            )
        finite = target - target == 0.0  # False for NaN and +-inf
        if self._last_s is None:
            self._last_s = now_s
            if self._initial is not None:
                self.OUT = float(self._initial)
            elif finite:
                self.OUT = float(target)
            if finite:
                self.TARGET = target
            return self.OUT
        dt = now_s - self._last_s
        self._last_s = now_s
        if not finite:
            return self.OUT
        self.TARGET = target
        if dt <= 0.0:
            return self.OUT
        out = self.OUT
        if target > out:
            step = rate_up_per_s * dt
            out = target if target - out <= step else out + step
        elif target < out:
            step = rate_down_per_s * dt
            out = target if out - target <= step else out - step
        self.OUT = out
        return out
