"""Exhaustive exploration of the real program's mode machine (plc/mode_space.py)
over the suite's abstract input alphabet: every reachable abstract state, the
invariants on every scan of every transition, and a way back to STOCK from
every state. `turner safety explore --alphabet full` runs the whole alphabet."""

from __future__ import annotations

import pytest

from dbc.contract import McuMode, Mode
from plc.image import OutputImage
from plc.mode_space import Letter, check, explore, mermaid, suite_alphabet, summary


@pytest.fixture(scope="module")
def exploration():
    letters = suite_alphabet()
    result = explore(letters=letters)
    print(summary(result, letters))  # state and transition counts in the log (-s)
    return result


@pytest.mark.hazard("H1", "H10", "H14")
def test_every_reachable_state_keeps_the_mode_invariants(exploration):
    """AUTO only from ARMING on the MCU's REMOTE, ARMING only on an arm edge
    with the switch OFF and the MCU in STOCK; MAINTENANCE left only with the
    switch OFF and a reset's release, or to FAULT on an unasked REMOTE; FAULT
    left only on a reset's release, to STOCK; silent in STOCK and MAINTENANCE."""
    assert exploration.violations == []
    assert {key[0] for key in exploration.states} == {m.name for m in Mode}


@pytest.mark.hazard("H5")
def test_from_every_reachable_state_a_path_leads_back_to_stock(exploration):
    assert exploration.no_way_back == []
    assert len(exploration.states) > 200  # the timers and latches are in the states


def test_the_mode_graph_is_drawn(exploration):
    text = mermaid(exploration)
    assert "ARMING --> AUTO" in text and "FAULT --> STOCK" in text
    assert "FAULT --> MAINTENANCE" in text  # a reset with the switch not known off
    assert "FAULT --> AUTO" not in text and "MAINTENANCE --> AUTO" not in text


def test_the_check_finds_a_forbidden_transition():
    """The invariants are not vacuous: a FAULT left to AUTO, and a silent mode
    that transmits, are reported."""
    letter = Letter("alive", "REMOTE", "OFF", "standstill", "none", False)
    inputs = {
        "mcu": McuMode.REMOTE,
        "switch_off": True,
        "estop": False,
        "arm": False,
        "reset": False,
        "released": False,
    }
    found = check(Mode.FAULT, [(0.0, inputs, OutputImage(mode=Mode.AUTO))], letter)
    assert any("FAULT left" in f for f in found) and any("AUTO without" in f for f in found)
    loud = OutputImage(mode=Mode.STOCK, transmit_drive_command=True)
    assert any("silent mode" in f for f in check(Mode.STOCK, [(0.0, inputs, loud)], letter))
