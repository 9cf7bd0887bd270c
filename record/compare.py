"""Comparing two recordings' channels message by message: what a replay changed.

Messages are paired in order per channel; identical means the same count and every
pair the same log time and the same message (bit for bit: JSON floats round-trip).
Otherwise the report gives how many differ, from when, and the largest difference
of each numeric field (``turner replay --compare``)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from record.reader import Recording


def _flat(prefix: str, value: Any, out: dict[str, Any]) -> None:
    if isinstance(value, dict):
        for k, v in value.items():
            _flat(f"{prefix}.{k}" if prefix else k, v, out)
    elif isinstance(value, list):
        for i, v in enumerate(value):
            _flat(f"{prefix}[{i}]", v, out)
    else:
        out[prefix] = value


@dataclass
class ChannelDiff:
    topic: str
    recorded: int
    replayed: int
    differing: int = 0  # messages (paired by order) that differ at all
    first_diff_s: float | None = None  # log time of the first, unix s
    max_abs: dict[str, float] = field(default_factory=dict)  # field -> largest difference
    changed: dict[str, int] = field(default_factory=dict)  # non-numeric fields: how often

    @property
    def identical(self) -> bool:
        return self.recorded == self.replayed and self.differing == 0


def compare(a: Recording, b: Recording, topics: tuple[str, ...]) -> list[ChannelDiff]:
    """Channel by channel, message by message (paired in order): what differs, how much."""
    out = []
    for topic in topics:
        ma, mb = a.topic(topic), b.topic(topic)
        d = ChannelDiff(topic, len(ma), len(mb))
        for x, y in zip(ma, mb, strict=False):
            if x.log_time_ns == y.log_time_ns and x.message == y.message:
                continue
            d.differing += 1
            if d.first_diff_s is None:
                d.first_diff_s = x.log_time_ns / 1e9
            fx, fy = {}, {}
            _flat("", x.message, fx)
            _flat("", y.message, fy)
            for k in fx.keys() | fy.keys():
                u, v = fx.get(k), fy.get(k)
                if u == v:
                    continue
                num = (int, float)
                if isinstance(u, num) and isinstance(v, num) and not isinstance(u, bool):
                    diff = abs(float(u) - float(v))
                    if math.isfinite(diff):
                        d.max_abs[k] = max(d.max_abs.get(k, 0.0), diff)
                else:
                    d.changed[k] = d.changed.get(k, 0) + 1
        out.append(d)
    return out


def format_compare(diffs: list[ChannelDiff], top: int = 6) -> str:
    """The differences as lines a person reads (``turner replay --compare``)."""
    lines = []
    for d in diffs:
        if d.identical:
            lines.append(f"{d.topic}: identical ({d.recorded} messages)")
            continue
        when = f", first at {d.first_diff_s:.3f} s" if d.first_diff_s is not None else ""
        lines.append(
            f"{d.topic}: {d.differing} of {min(d.recorded, d.replayed)} messages differ"
            f" (recorded {d.recorded}, replayed {d.replayed}){when}"
        )
        worst = sorted(d.max_abs.items(), key=lambda kv: -kv[1])[:top]
        for k, v in worst:
            lines.append(f"    {k}: max |diff| {v:.6g}")
        for k, n in sorted(d.changed.items(), key=lambda kv: -kv[1])[:top]:
            lines.append(f"    {k}: changed in {n} messages")
    return "\n".join(lines)
