"""A windrow keeps its identity when a new LiDAR map detects it again: pure logic.

Each detected ridge is compared with the plant's known windrows by the mean
distance of points along one ridge to the other polyline (both ways, the
larger). A detection within ``max_distance_m`` of exactly one known windrow,
and clearly nearer to it than to any other (the runner-up at least
``margin`` times farther), takes that windrow's id. One within reach of
several, or two detections claiming the same windrow, is *ambiguous*: left
for the operator to confirm. Nothing near: a new windrow. A known windrow
no detection matched is *missing* (broken up, or not seen this time: the
operator says which).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

Ridge = Sequence[Sequence[float]]


def _point_to_segment(p: tuple[float, float], a: Sequence[float], b: Sequence[float]) -> float:
    ax, ay, bx, by = a[0], a[1], b[0], b[1]
    dx, dy = bx - ax, by - ay
    den = dx * dx + dy * dy
    t = 0.0 if den == 0 else max(0.0, min(1.0, ((p[0] - ax) * dx + (p[1] - ay) * dy) / den))
    return math.hypot(p[0] - (ax + t * dx), p[1] - (ay + t * dy))


def _samples(ridge: Ridge, n: int = 16) -> list[tuple[float, float]]:
    seg = [math.dist(ridge[i][:2], ridge[i + 1][:2]) for i in range(len(ridge) - 1)]
    total = sum(seg) or 1.0
    out = []
    for k in range(n):
        d, i = total * k / (n - 1), 0
        while i < len(seg) - 1 and d > seg[i]:
            d -= seg[i]
            i += 1
        f = 0.0 if seg[i] == 0 else min(1.0, d / seg[i])
        a, b = ridge[i], ridge[i + 1]
        out.append((a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1])))
    return out


def _mean_distance(a: Ridge, b: Ridge) -> float:
    pts = _samples(a)
    return sum(
        min(_point_to_segment(p, b[i], b[i + 1]) for i in range(len(b) - 1)) for p in pts
    ) / len(pts)


def ridge_distance(a: Ridge, b: Ridge) -> float:
    """How far apart two ridges lie (metres; symmetric; 0 for the same line)."""
    return max(_mean_distance(a, b), _mean_distance(b, a))


@dataclass
class Matching:
    matched: dict[str, str] = field(default_factory=dict)  # detected id -> known id
    new: list[str] = field(default_factory=list)
    ambiguous: dict[str, list[str]] = field(default_factory=dict)  # detected id -> candidates
    missing: list[str] = field(default_factory=list)


def match_windrows(
    known: dict[str, Ridge],
    detected: dict[str, Ridge],
    max_distance_m: float = 2.0,
    margin: float = 2.0,
) -> Matching:
    """Match a new detection to the known windrows (see the module's rules)."""
    out = Matching()
    claims: dict[str, list[str]] = {}
    for det_id, ridge in sorted(detected.items()):
        near = sorted(
            (d, kid)
            for kid, kr in known.items()
            if (d := ridge_distance(ridge, kr)) <= max_distance_m
        )
        if not near:
            out.new.append(det_id)
        elif len(near) == 1 or near[1][0] >= margin * max(near[0][0], 1e-6):
            claims.setdefault(near[0][1], []).append(det_id)
        else:
            out.ambiguous[det_id] = [kid for _, kid in near]
    for kid, dets in claims.items():
        if len(dets) == 1:
            out.matched[dets[0]] = kid
        else:
            for det_id in dets:
                out.ambiguous[det_id] = [kid]
    taken = set(out.matched.values()) | {k for c in out.ambiguous.values() for k in c}
    out.missing = sorted(k for k in known if k not in taken)
    return out
