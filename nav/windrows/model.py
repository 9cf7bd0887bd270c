"""What detection reports per windrow: its geometry, the obstacles beside it, the errors.

Windrow ids follow sensing/windrow_ids.py's numbering rule, the one the
simulated plant's truth uses too.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


class WindrowError(ValueError):
    """Input that cannot give windrows (the message says what and where)."""


@dataclass(frozen=True)
class DetectedWindrow:
    """One windrow as detection found it, in the cloud's own coordinates (map)."""

    id: int
    ridge: np.ndarray  # (K, 3): x, y, z of the crest, tip to tip
    base_outline: np.ndarray  # (L, 2) closed ring of the base
    turning_line: np.ndarray  # (T, 2) the line the drum should follow
    turning_line_kind: str  # "straight" | "curve"
    coverage: float  # share of the base inside the clear width along the turning line
    length_m: float  # tip to tip along the ridge
    base_width_m: float  # median base width
    height_m: float  # median crest height above the ground
    volume_m3: float
    confidence: float  # 0..1
    points: int  # points of the full cloud assigned to it
    figures: dict = field(default_factory=dict)  # diagnostics (fit residuals, shape scores)

    @property
    def start(self) -> np.ndarray:
        return self.ridge[0, :2]

    @property
    def end(self) -> np.ndarray:
        return self.ridge[-1, :2]


@dataclass(frozen=True)
class Obstacle:
    """Something standing on the yard that is not a windrow (cluster outline)."""

    outline: np.ndarray  # (L, 2) closed ring, map coordinates
    height_m: float
    reason: str  # why it is no windrow
    points: int
