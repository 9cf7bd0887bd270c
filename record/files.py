"""Whole recordings: a summary (channels, schemas, counts, size per minute), the
merge of the nodes' files into one on a common clock, a cut of the first seconds.

The common clock is the log time every node writes: this computer's wall clock at
receipt (record/writer.py). Nodes on one computer share it; a node on another is
shifted by its ``offsets_s`` (its clock minus the common one, e.g. from chrony)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from record.reader import Recording, read_recording
from record.writer import Recorder


def summary(rec: Recording) -> dict[str, Any]:
    """What a recording holds, as JSON-able figures."""
    counts = rec.counts()
    times = [m.log_time_ns for m in rec.messages]
    duration_s = (max(times) - min(times)) / 1e9 if times else 0.0
    size = rec.path.stat().st_size
    from record.layout import field_paths

    per_topic_bytes: dict[str, int] = {}
    fields: dict[str, set[str]] = {}
    for m in rec.messages:
        fields.setdefault(m.topic, set()).update(field_paths(m.message))  # optional ones too
        per_topic_bytes[m.topic] = per_topic_bytes.get(m.topic, 0) + len(
            json.dumps(m.message, separators=(",", ":"))
        )
    return {
        "file": str(rec.path),
        "complete": rec.complete,
        "end": rec.end,
        "bytes": size,
        "duration_s": round(duration_s, 3),
        "mb_per_minute": round(size / 1e6 / (duration_s / 60.0), 3) if duration_s else None,
        "chunks": rec.chunks,
        "messages": len(rec.messages),
        "channels": {
            t: {
                "schema": rec.channels.get(t, ""),
                "messages": counts.get(t, 0),
                "rate_hz": round(counts.get(t, 0) / duration_s, 2) if duration_s else None,
                "json_bytes": per_topic_bytes.get(t, 0),
                "fields": sorted(fields.get(t, ())),
            }
            for t in sorted(rec.channels)
        },
        "metadata": sorted(rec.metadata),
    }


def _copy(
    recs: list[tuple[Recording, float]], out: str | Path, node: str, until_ns: int | None = None
) -> Recorder:
    meta: dict[str, dict[str, str]] = {}
    for rec, _ in recs:
        meta.update(rec.metadata)
    w = Recorder(out, node, flush_s=1e9, metadata=meta, events=False)
    merged = []
    for rec, offset_s in recs:
        shift = int(round(offset_s * 1e9))
        merged += [(m.log_time_ns - shift, i, m) for i, m in enumerate(rec.messages)]
    merged.sort(key=lambda x: (x[0], x[1]))
    for t_ns, _i, m in merged:
        if until_ns is not None and t_ns > until_ns:
            break
        w.write_ns(m.topic, m.message, t_ns)
    w.close()
    return w


def merge(paths: list[str | Path], out: str | Path, offsets_s: dict[str, float] | None = None):
    """The files' messages in one MCAP in log-time order (stable per file); the
    metadata of each (nav.setup, ...) carried over. Returns the merged Recorder."""
    offsets_s = offsets_s or {}
    recs = [(read_recording(p), offsets_s.get(Path(p).stem, 0.0)) for p in paths]
    return _copy(recs, out, "merge")


def cut(path: str | Path, out: str | Path, seconds: float):
    """The first ``seconds`` of a recording as a complete file (a small fixture)."""
    rec = read_recording(path)
    t0 = min(m.log_time_ns for m in rec.messages)
    return _copy([(rec, 0.0)], out, "cut", t0 + int(seconds * 1e9))
