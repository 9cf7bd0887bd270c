"""The mode machine as a Mermaid state diagram, drawn by `transitions`."""

from __future__ import annotations

from transitions.extensions import GraphMachine

from dbc.contract import Mode
from plc.program import TRANSITIONS


def mode_diagram() -> str:
    machine = GraphMachine(
        states=[m.name for m in Mode],
        transitions=TRANSITIONS,
        initial=Mode.STOCK.name,
        auto_transitions=False,
        graph_engine="mermaid",
    )
    text = machine.get_graph().draw(None)
    keep = [
        line
        for line in text.splitlines()
        if line.strip()
        and not line.strip().startswith(("classDef", "Class ", "---", "State Machine"))
    ]
    return "\n".join(keep) + "\n"
