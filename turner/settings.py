"""A library's typed settings from the parsed command line: the one place that
turns an ``argparse.Namespace`` into the dataclass a library function takes."""

from __future__ import annotations

import argparse
import dataclasses
from typing import Any, TypeVar

Settings = TypeVar("Settings")


def from_args(cls: type[Settings], args: argparse.Namespace) -> Settings:
    """``cls`` with each of its fields taken from ``args`` (same names)."""
    names = (f.name for f in dataclasses.fields(cls))  # type: ignore[arg-type]
    values: dict[str, Any] = {n: getattr(args, n) for n in names if hasattr(args, n)}
    return cls(**values)
