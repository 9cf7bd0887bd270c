"""Reading a recording, also one a crash cut off.

``read_recording(path)`` reads the file sequentially (mcap's stream reader: no
summary needed) and stops at the first record it cannot read whole: a file cut off
mid-chunk yields every message of its complete chunks, and ``Recording.end`` says
where and why it ended. A file that is not MCAP is a ``RecordingError`` naming the
file; ``require(...)`` names the channels a use needs that the file lacks.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

MAGIC = b"\x89MCAP0\r\n"


class RecordingError(Exception):
    """Not a recording, or not the one a use needs (the CLI exits 2 with it)."""


@dataclass(frozen=True, slots=True)
class Message:
    topic: str
    log_time_ns: int
    message: dict[str, Any]
    schema_name: str


@dataclass
class Recording:
    """What was read: the messages in file order, the channels, where it ended."""

    path: Path
    messages: list[Message] = field(default_factory=list)
    channels: dict[str, str] = field(default_factory=dict)  # topic -> schema name
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    complete: bool = False  # the footer was read: the file was closed properly
    end: str = ""  # where reading ended, for a cut-off file
    chunks: int = 0
    # A bag of standard messages (record/ros2.py): the raw channels were built from
    # them (sources: channel -> the bag's topic), and no control step was recorded.
    standard: bool = False
    sources: dict[str, str] = field(default_factory=dict)

    def topic(self, topic: str) -> list[Message]:
        return [m for m in self.messages if m.topic == topic]

    def counts(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for m in self.messages:
            out[m.topic] = out.get(m.topic, 0) + 1
        return out

    def require(self, topics: Iterable[str], use: str) -> None:
        """Raise naming the channels ``use`` needs that this recording has no message on."""
        have = {m.topic for m in self.messages}
        missing = [t for t in topics if t not in have]
        if missing and self.sources:  # name the bag's topics, not the channels
            names = [f"{self.sources.get(t, t)} topic (for {t})" for t in missing]
            have_topics = sorted({self.sources.get(t, t) for t in have})
            raise RecordingError(
                f"{self.path}: no {', '.join(names)} (needed for {use}; it has "
                f"{', '.join(have_topics) or 'no messages'})"
            )
        if missing:
            raise RecordingError(
                f"{self.path}: no {', '.join(missing)} channel{'s' if len(missing) > 1 else ''} "
                f"(needed for {use}; it has {', '.join(sorted(have)) or 'no messages'})"
            )


def read_recording(path: str | Path, topics: Iterable[str] | None = None) -> Recording:
    """Every message of ``path`` (of ``topics`` only, if given) up to its last whole chunk."""
    from mcap.records import Channel, Chunk, Footer, Metadata, Schema
    from mcap.records import Message as McapMessage
    from mcap.stream_reader import StreamReader, breakup_chunk

    path = Path(path)
    try:
        with open(path, "rb") as f:
            head = f.read(len(MAGIC))
    except OSError as err:
        raise RecordingError(f"{path}: cannot read: {err.strerror or err}") from err
    if head != MAGIC:
        raise RecordingError(f"{path}: not an MCAP file (no MCAP magic at its start)")
    wanted = set(topics) if topics is not None else None
    rec = Recording(path)
    schemas: dict[int, str] = {}
    chans: dict[int, tuple[str, str]] = {}

    def take(r: Any) -> None:
        if isinstance(r, Schema):
            schemas[r.id] = r.name
        elif isinstance(r, Channel):
            name = schemas.get(r.schema_id, "")
            chans[r.id] = (r.topic, name)
            rec.channels[r.topic] = name
        elif isinstance(r, McapMessage):
            topic, name = chans.get(r.channel_id, ("", ""))
            if wanted is not None and topic not in wanted:
                return
            rec.messages.append(Message(topic, r.log_time, json.loads(r.data), name))
        elif isinstance(r, Metadata):
            rec.metadata[r.name] = dict(r.metadata)

    with open(path, "rb") as f:
        reader = StreamReader(f, emit_chunks=True)
        try:
            for r in reader.records:
                if isinstance(r, Chunk):
                    inner = breakup_chunk(r)  # whole, or not at all
                    for x in inner:
                        take(x)
                    rec.chunks += 1
                elif isinstance(r, Footer):
                    rec.complete = True
                else:
                    take(r)
        except Exception as err:  # noqa: BLE001 - a cut-off or damaged tail: stop here
            rec.end = (
                f"cut off at byte {f.tell()} of {path.stat().st_size} after {rec.chunks} "
                f"complete chunks ({type(err).__name__}); the last message read is at "
                + (f"{rec.messages[-1].log_time_ns / 1e9:.3f} s" if rec.messages else "none")
            )
    if rec.complete:
        rec.end = f"complete: {rec.chunks} chunks, {len(rec.messages)} messages"
    return rec


def messages(rec: Recording, topics: Iterable[str]) -> Iterator[Message]:
    """The messages on ``topics`` in log-time order (stable within a time)."""
    want = set(topics)
    yield from sorted((m for m in rec.messages if m.topic in want), key=lambda m: m.log_time_ns)
