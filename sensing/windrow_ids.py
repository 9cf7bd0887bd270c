"""The one rule that numbers windrows.

Ids must mean the same windrow to the operator, to the route planner and to
the simulated plant's ground truth, so there is one numbering rule, here: the
dominant direction of the windrows (their axes' length-weighted mean as
axial data, so a windrow pointing either way counts the same) is turned to
point east-ish (angle in (-90, 90] deg); windrows are numbered 1, 2, ...
from left to right looking along it (by their centroid across that
direction; ties by the centroid along it). Reordering the input or
reversing a windrow's points changes no id.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np


def dominant_direction(lines: Sequence[np.ndarray]) -> np.ndarray:
    """Unit vector of the windrows' mean axis, pointing into x >= 0 (east-ish)."""
    c = s = 0.0
    for line in lines:
        pts = np.asarray(line, dtype=float)[:, :2]
        d = pts[-1] - pts[0]
        length = float(np.hypot(*d))
        if length <= 0.0:
            continue
        a = math.atan2(d[1], d[0])
        c += length * math.cos(2 * a)
        s += length * math.sin(2 * a)
    angle = 0.5 * math.atan2(s, c) if (c or s) else 0.0
    if angle <= -math.pi / 2:
        angle += math.pi
    if angle > math.pi / 2:
        angle -= math.pi
    return np.array([math.cos(angle), math.sin(angle)])


def number_windrows(lines: Sequence[np.ndarray]) -> list[int]:
    """The id (1-based) of each line (a windrow's centreline or ridge, (M, >=2))."""
    if not lines:
        return []
    d = dominant_direction(lines)
    right = np.array([d[1], -d[0]])  # to the right looking along d
    cent = [np.asarray(line, dtype=float)[:, :2].mean(axis=0) for line in lines]
    keys = [(round(float(c @ right), 3), round(float(c @ d), 3)) for c in cent]
    order = sorted(range(len(lines)), key=lambda i: keys[i])
    ids = [0] * len(lines)
    for rank, i in enumerate(order, start=1):
        ids[i] = rank
    return ids
