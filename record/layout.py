"""The Foxglove layout (docs/foxglove-layout.json) against a recording: every topic a
panel names must be a channel the recording has, every message path a field its
messages carry. ``turner record summary --json`` lists each channel's fields, so a
run's summary is enough to check a layout against it."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

LAYOUT = Path(__file__).resolve().parents[1] / "docs" / "foxglove-layout.json"


def field_paths(message: Any, prefix: str = "") -> set[str]:
    """A message's fields as Foxglove message paths (``a.b``; lists as ``a``)."""
    out: set[str] = set()
    if isinstance(message, dict):
        for k, v in message.items():
            p = f"{prefix}.{k}" if prefix else k
            out.add(p)
            out |= field_paths(v, p)
    elif isinstance(message, list) and message and isinstance(message[0], dict):
        out |= field_paths(message[0], prefix)
    return out


def layout_references(layout: dict[str, Any]) -> list[tuple[str, str]]:
    """(panel, message path or topic) of every reference in the layout's panels."""
    refs: list[tuple[str, str]] = []
    for panel, cfg in layout.get("configById", {}).items():
        for topic in cfg.get("topics", {}):
            refs.append((panel, topic))
        for key in ("followTopic", "topicToRender"):
            if key in cfg:
                refs.append((panel, cfg[key]))
        for topic in cfg.get("topicColors", {}):
            refs.append((panel, topic))
        for p in cfg.get("paths", []):
            refs.append((panel, p["value"]))
    return refs


def check_layout(
    layout: dict[str, Any], channels: dict[str, str], fields: dict[str, list[str]]
) -> list[str]:
    """What the layout names that the recording lacks (empty: it opens whole)."""
    problems = []
    names = sorted(channels, key=len, reverse=True)
    for panel, ref in layout_references(layout):
        topic = next((t for t in names if ref == t or ref.startswith(t + ".")), None)
        if topic is None:
            problems.append(f"{panel}: {ref}: no such channel")
            continue
        path = ref[len(topic) + 1 :]
        if path and path not in fields.get(topic, []):
            problems.append(f"{panel}: {ref}: {topic} has no field {path}")
    return problems


def load_layout(path: str | Path = LAYOUT) -> dict[str, Any]:
    return json.loads(Path(path).read_text())
