"""IEC 61131-3 standard function blocks against the standard's semantics,
first-scan cases included. Times are the scan's ``now_s``; no clock is read."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from plc.blocks import CTU, CTU_MAX, F_TRIG, LIMIT, R_TRIG, RAMP, RS, SR, TOF, TON, TP

# -- TON ------------------------------------------------------------------------


def test_ton_delays_rising_edge_and_resets_et_when_in_falls() -> None:
    ton = TON(PT=0.2)
    assert ton(IN=False, now_s=0.0) is False and ton.ET == 0.0
    assert ton(IN=True, now_s=1.0) is False and ton.ET == 0.0
    assert ton(IN=True, now_s=1.1) is False and pytest.approx(0.1) == ton.ET
    assert ton(IN=True, now_s=1.2) is True and ton.ET == 0.2
    assert ton(IN=True, now_s=5.0) is True and ton.ET == 0.2  # ET stops at PT
    assert ton(IN=False, now_s=5.01) is False and ton.ET == 0.0
    # A new period of IN starts timing afresh.
    assert ton(IN=True, now_s=6.0) is False
    assert ton(IN=True, now_s=6.19) is False
    assert ton(IN=True, now_s=6.2) is True


def test_timers_fire_on_the_exact_scan_of_a_float_grid() -> None:
    """10 ms scans at t0 + k * 0.01 (floats): a 0.2 s TON fires on scan 20,
    not 21, and a 0.2 s TP lasts exactly 20 scans."""
    ton, tp = TON(PT=0.2), TP(PT=0.2)
    t0 = 1234.5
    q_ton = [ton(IN=True, now_s=t0 + k * 0.01) for k in range(30)]
    q_tp = [tp(IN=True, now_s=t0 + k * 0.01) for k in range(30)]
    assert q_ton.index(True) == 20
    assert q_tp.count(True) == 20 and q_tp[:20] == [True] * 20


def test_ton_short_pulses_never_reach_q() -> None:
    ton = TON(PT=0.05)
    for k in range(100):
        assert ton(IN=k % 4 != 3, now_s=k * 0.01) is False  # IN true 30 ms at a time


def test_ton_first_scan_with_in_true_starts_timing_and_zero_pt_passes_through() -> None:
    ton = TON()
    assert ton(IN=True, PT=0.1, now_s=3.0) is False
    assert ton(IN=True, now_s=3.1) is True
    zero = TON(PT=0.0)
    assert zero(IN=True, now_s=0.0) is True
    assert zero(IN=False, now_s=0.0) is False


def test_timer_refuses_negative_or_nan_pt() -> None:
    for bad in (-0.1, math.nan, math.inf):
        with pytest.raises(ValueError, match="PT"):
            TON(PT=bad)
        with pytest.raises(ValueError, match="PT"):
            TP()(IN=True, PT=bad, now_s=0.0)


# -- TOF ------------------------------------------------------------------------


def test_tof_q_follows_in_up_and_stays_true_for_pt_after_it_falls() -> None:
    tof = TOF(PT=0.3)
    assert tof(IN=False, now_s=0.0) is False and tof.ET == 0.0  # never on: Q FALSE
    assert tof(IN=True, now_s=1.0) is True and tof.ET == 0.0
    assert tof(IN=False, now_s=2.0) is True and tof.ET == 0.0
    assert tof(IN=False, now_s=2.2) is True and pytest.approx(0.2) == tof.ET
    assert tof(IN=False, now_s=2.3) is False and tof.ET == 0.3
    assert tof(IN=False, now_s=9.0) is False and tof.ET == 0.3  # ET holds at PT
    assert tof(IN=True, now_s=9.1) is True and tof.ET == 0.0


def test_tof_in_back_on_during_delay_restarts_the_delay() -> None:
    tof = TOF(PT=0.3)
    tof(IN=True, now_s=0.0)
    tof(IN=False, now_s=0.1)
    assert tof(IN=True, now_s=0.3) is True
    assert tof(IN=False, now_s=0.35) is True
    assert tof(IN=False, now_s=0.6) is True  # 0.25 s after the second fall
    assert tof(IN=False, now_s=0.65) is False


# -- TP -------------------------------------------------------------------------


def test_tp_pulse_has_length_pt_whatever_in_does() -> None:
    tp = TP(PT=0.5)
    assert tp(IN=True, now_s=0.0) is True
    assert tp(IN=False, now_s=0.1) is True  # IN drops: the pulse goes on
    assert tp(IN=False, now_s=0.49) is True and pytest.approx(0.49) == tp.ET
    assert tp(IN=False, now_s=0.5) is False and tp.ET == 0.0  # IN FALSE: ET back to 0


def test_tp_is_not_retriggerable_while_running() -> None:
    tp = TP(PT=0.5)
    assert tp(IN=True, now_s=0.0) is True
    assert tp(IN=False, now_s=0.2) is True
    assert tp(IN=True, now_s=0.3) is True  # a second rising edge during the pulse...
    assert tp(IN=True, now_s=0.5) is False  # ...does not extend it
    assert tp.ET == 0.5  # IN still TRUE: ET holds at PT
    assert tp(IN=True, now_s=2.0) is False and tp.ET == 0.5  # no new pulse without an edge
    assert tp(IN=False, now_s=2.1) is False and tp.ET == 0.0
    assert tp(IN=True, now_s=2.2) is True  # a new edge after the pulse: a new pulse
    assert tp(IN=True, now_s=2.7) is False


def test_tp_first_scan_with_in_true_fires() -> None:
    tp = TP(PT=0.1)
    assert tp(IN=True, now_s=10.0) is True


# -- edges ----------------------------------------------------------------------


def test_r_trig_first_scan_clk_true_gives_q_true() -> None:
    r = R_TRIG()
    assert r(CLK=True) is True
    assert r(CLK=True) is False
    assert r(CLK=False) is False
    assert r(CLK=True) is True


def test_r_trig_first_scan_clk_false_gives_nothing() -> None:
    r = R_TRIG()
    assert r(CLK=False) is False


def test_f_trig_first_scan_clk_false_gives_q_true() -> None:
    """IEC 61131-3 ed. 3: F_TRIG's memory starts TRUE."""
    f = F_TRIG()
    assert f(CLK=False) is True
    assert f(CLK=False) is False
    assert f(CLK=True) is False
    assert f(CLK=False) is True


def test_f_trig_first_scan_clk_true_gives_nothing() -> None:
    f = F_TRIG()
    assert f(CLK=True) is False
    assert f(CLK=False) is True


@settings(max_examples=200)
@given(st.lists(st.booleans(), max_size=50))
def test_edges_fire_exactly_on_changes(clk: list[bool]) -> None:
    """R_TRIG fires exactly where CLK goes FALSE -> TRUE (with FALSE before the
    first scan); F_TRIG exactly where CLK goes TRUE -> FALSE (with TRUE before
    the first scan)."""
    r, f = R_TRIG(), F_TRIG()
    prev_r, prev_f = False, True
    for c in clk:
        assert r(CLK=c) == (c and not prev_r)
        assert f(CLK=c) == (prev_f and not c)
        prev_r = prev_f = c


# -- bistables ------------------------------------------------------------------


def test_sr_is_set_dominant() -> None:
    sr = SR()
    assert sr(S1=True, R=True) is True  # both: set wins
    assert sr(S1=False, R=False) is True  # memory
    assert sr(S1=False, R=True) is False
    assert sr(S1=False, R=False) is False
    assert sr(S1=True, R=False) is True and sr.Q1 is True and sr.Q is True


def test_rs_is_reset_dominant() -> None:
    rs = RS()
    assert rs(S=True, R1=True) is False  # both: reset wins
    assert rs(S=True, R1=False) is True
    assert rs(S=False, R1=False) is True  # memory
    assert rs(S=True, R1=True) is False
    assert rs.Q1 is False and rs.Q is False


# -- CTU ------------------------------------------------------------------------


def test_ctu_counts_rising_edges_and_q_at_pv() -> None:
    ctu = CTU(PV=3)
    seq = [True, True, False, True, False, False, True, True]  # edges at 0, 3, 6
    qs = [ctu(CU=c) for c in seq]
    assert ctu.CV == 3
    assert qs == [False, False, False, False, False, False, True, True]


def test_ctu_first_scan_cu_true_counts() -> None:
    ctu = CTU(PV=1)
    assert ctu(CU=True) is True and ctu.CV == 1


def test_ctu_reset_is_dominant_and_edge_memory_runs_during_reset() -> None:
    ctu = CTU(PV=2)
    ctu(CU=True)
    ctu(CU=False)
    assert ctu.CV == 1
    assert ctu(CU=True, RESET=True) is False and ctu.CV == 0  # edge during RESET: no count
    assert ctu(CU=True, RESET=False) is False and ctu.CV == 0  # CU still TRUE: no new edge
    ctu(CU=False)
    ctu(CU=True)
    assert ctu.CV == 1


def test_ctu_pv_zero_gives_q_true_and_pv_can_change() -> None:
    ctu = CTU()
    assert ctu(CU=False) is True  # CV 0 >= PV 0
    assert ctu(CU=False, PV=1) is False
    assert ctu(CU=True) is True


def test_ctu_saturates_at_max() -> None:
    ctu = CTU(PV=CTU_MAX)
    ctu.CV = CTU_MAX - 1
    ctu(CU=True)
    assert ctu.CV == CTU_MAX and ctu.Q
    ctu(CU=False)
    ctu(CU=True)
    assert ctu.CV == CTU_MAX  # no overflow


# -- LIMIT ----------------------------------------------------------------------


def test_limit_clamps_and_passes_inside() -> None:
    assert LIMIT(-1.0, 0.5, 1.0) == 0.5
    assert LIMIT(-1.0, -3.0, 1.0) == -1.0
    assert LIMIT(-1.0, 3.0, 1.0) == 1.0
    assert LIMIT(0, 5, 5) == 5
    assert LIMIT(-1.0, -math.inf, 1.0) == -1.0


def test_limit_propagates_nan_and_refuses_inverted_bounds() -> None:
    assert math.isnan(LIMIT(-1.0, math.nan, 1.0))
    with pytest.raises(ValueError, match="MN"):
        LIMIT(1.0, 0.0, -1.0)


# -- RAMP -----------------------------------------------------------------------


def test_ramp_first_call_takes_target_then_limits_rise_and_fall() -> None:
    r = RAMP()
    assert r(5.0, 1.0, 2.0, now_s=0.0) == 5.0  # first call: initialised to the target
    assert r(10.0, 1.0, 2.0, now_s=1.0) == pytest.approx(6.0)  # rising at 1/s
    assert r(0.0, 1.0, 2.0, now_s=2.0) == pytest.approx(4.0)  # falling at 2/s
    assert r(3.5, 1.0, 2.0, now_s=3.0) == pytest.approx(3.5)  # reached within the step
    assert r(3.5, 1.0, 2.0, now_s=4.0) == 3.5


def test_ramp_falling_means_toward_lower_value_in_negative_range() -> None:
    r = RAMP(initial=0.0)
    assert r(-10.0, 1.0, 3.0, now_s=0.0) == 0.0  # initial value given: starts there
    assert r(-10.0, 1.0, 3.0, now_s=1.0) == pytest.approx(-3.0)  # toward lower: down rate
    assert r(10.0, 1.0, 3.0, now_s=2.0) == pytest.approx(-2.0)  # toward higher: up rate


def test_ramp_holds_on_non_finite_target_and_backward_time() -> None:
    r = RAMP(initial=1.0)
    r(1.0, 1.0, 1.0, now_s=0.0)
    assert r(math.nan, 1.0, 1.0, now_s=1.0) == 1.0
    assert r(math.inf, 1.0, 1.0, now_s=2.0) == 1.0
    assert r(5.0, 1.0, 1.0, now_s=1.5) == 1.0  # time went back: no step
    assert r(5.0, 1.0, 1.0, now_s=2.5) == pytest.approx(2.0)


def test_ramp_refuses_bad_rates_and_reset_reinitialises() -> None:
    r = RAMP()
    with pytest.raises(ValueError, match="rates"):
        r(1.0, -1.0, 1.0, now_s=0.0)
    with pytest.raises(ValueError, match="rates"):
        r(1.0, 1.0, math.nan, now_s=0.0)
    r(2.0, 1.0, 1.0, now_s=0.0)
    r.reset()
    assert r(7.0, 1.0, 1.0, now_s=1.0) == 7.0
    r.reset(0.0)
    assert r.OUT == 0.0 and r(7.0, 1.0, 1.0, now_s=2.0) == 0.0


@settings(max_examples=200)
@given(
    st.lists(
        st.tuples(
            st.floats(-100, 100, allow_nan=False),
            st.floats(0.0, 0.5, allow_nan=False),
        ),
        min_size=1,
        max_size=40,
    ),
    st.floats(0.0, 10.0),
    st.floats(0.0, 10.0),
)
def test_ramp_step_is_bounded_by_rate_times_dt_and_never_overshoots(
    steps: list[tuple[float, float]], up: float, down: float
) -> None:
    """Whatever the targets and time steps: each rise is at most up * dt, each
    fall at most down * dt, and OUT never passes the target it moves toward."""
    r = RAMP(initial=0.0)
    t = 0.0
    out = r(0.0, up, down, now_s=t)
    for target, dt in steps:
        t += dt
        new = r(target, up, down, now_s=t)
        assert new - out <= up * dt + 1e-9
        assert out - new <= down * dt + 1e-9
        lo, hi = min(out, target), max(out, target)
        assert lo - 1e-9 <= new <= hi + 1e-9
        out = new


@settings(max_examples=200)
@given(st.lists(st.tuples(st.booleans(), st.integers(1, 30)), max_size=30))
def test_ton_q_iff_in_held_for_pt(seq: list[tuple[bool, int]]) -> None:
    """TON's Q is TRUE exactly when IN has been TRUE on every scan for at
    least PT (integer times, PT = 5)."""
    ton = TON(PT=5)
    t = 0
    held_since: int | None = None
    for value, dt in seq:
        t += dt
        held_since = (held_since if held_since is not None else t) if value else None
        q = ton(IN=value, now_s=float(t))
        assert q == (held_since is not None and t - held_since >= 5)
        assert 0.0 <= ton.ET <= 5
