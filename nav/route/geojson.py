"""route.geojson: the planned route, which navigation follows (``turner nav --follow``).

A FeatureCollection in the map's coordinates, one LineString per segment in
driving order; properties ``kind`` (approach, lead_in, windrow, lead_out,
run_out, turn, park), ``drum`` (requested on this segment), ``windrow_id``,
``reverse`` (through the windrow against its ridge's direction),
``length_m`` and ``s_start_m`` (arc length along the route where the
segment begins). The foreign member ``route`` holds the order, the total
length, the turning radius and the exact checks (nav.route.planner.check_route).

``read_route`` gives navigation what it follows: the points (map
coordinates), the arc-length intervals with the drum on, and the windrow
intervals (for the logs and the bench's figures).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from nav.route.planner import Route
from nav.route.site import RouteError
from sensing.cloud_io import write_text_atomic

KINDS = ("approach", "lead_in", "windrow", "lead_out", "run_out", "turn", "park")


def route_collection(route: Route, checks: dict | None = None) -> dict:
    o = np.asarray(route.origin_xy)
    feats = []
    s = 0.0
    for seg in route.segments:
        xy = seg.poses[:, :2] + o
        feats.append(
            {
                "type": "Feature",
                "geometry": {
                    "type": "LineString",
                    "coordinates": [[round(float(x), 4), round(float(y), 4)] for x, y in xy],
                },
                "properties": {
                    "kind": seg.kind,
                    "drum": seg.drum,
                    "windrow_id": seg.windrow_id,
                    "reverse": seg.reverse,
                    "length_m": round(seg.length_m, 3),
                    "s_start_m": round(s, 3),
                },
            }
        )
        s += seg.length_m
    p = route.params
    return {
        "type": "FeatureCollection",
        "features": feats,
        "route": {
            "order": [{"windrow_id": wid, "reverse": rev} for wid, rev in route.order],
            "length_m": round(route.length_m, 3),
            "min_turn_radius_m": p.min_turn_radius_m,
            "lead_in_m": p.lead_in_m,
            "run_out_m": p.run_out_m,
            "lead_out_m": p.lead_out_m,
            "footprint_m": [p.length_m, p.outer_width_m],
            "clear_width_m": p.clear_width_m,
            "checks": checks or {},
            **route.info,
        },
    }


def write_route(path: str | Path, route: Route, checks: dict | None = None) -> Path:
    return write_text_atomic(path, json.dumps(route_collection(route, checks), indent=1) + "\n")


@dataclass(frozen=True)
class FollowRoute:
    points: np.ndarray  # (N, 2) map coordinates, joints not repeated
    drum_s: tuple[tuple[float, float], ...]  # arc-length intervals with the drum requested
    windrow_s: tuple[tuple[int, float, float], ...]  # (id, s0, s1) of each traverse
    length_m: float


def read_route(path: str | Path) -> FollowRoute:
    """What navigation follows, from a route.geojson (RouteError says what is wrong)."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except OSError as err:
        raise RouteError(f"cannot read {path}: {err.strerror}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise RouteError(f"{path}: not valid JSON ({err})") from None
    feats = data.get("features") if isinstance(data, dict) else None
    if not isinstance(feats, list) or not feats:
        raise RouteError(f"{path}: not a route (a FeatureCollection of segments)")
    pts: list[np.ndarray] = []
    drum: list[tuple[float, float]] = []
    traverses: list[tuple[int, float, float]] = []
    s = 0.0
    for i, f in enumerate(feats):
        where = f"{path}: features[{i}]"
        geom = (f or {}).get("geometry") or {}
        props = (f or {}).get("properties") or {}
        if geom.get("type") != "LineString":
            raise RouteError(f"{where}: a segment must be a LineString")
        try:
            xy = np.asarray(geom.get("coordinates"), dtype=float)[:, :2]
        except (TypeError, ValueError, IndexError):
            raise RouteError(f"{where}: bad coordinates") from None
        if len(xy) < 2 or not np.isfinite(xy).all():
            raise RouteError(f"{where}: needs two or more finite points")
        if props.get("kind") not in KINDS:
            raise RouteError(f"{where}.properties.kind: one of {', '.join(KINDS)}")
        if pts and np.hypot(*(pts[-1][-1] - xy[0])) > 0.05:
            raise RouteError(f"{where}: does not start where the previous segment ends")
        length = float(np.hypot(*np.diff(xy, axis=0).T).sum())
        if props.get("drum") is True:
            if drum and abs(drum[-1][1] - s) < 1e-6:
                drum[-1] = (drum[-1][0], s + length)
            else:
                drum.append((s, s + length))
        if props.get("kind") == "windrow":
            wid = props.get("windrow_id")
            traverses.append((int(wid) if isinstance(wid, int) else -1, s, s + length))
        pts.append(xy if not pts else xy[1:])
        s += length
    points = np.vstack(pts)
    if not math.isfinite(s) or s <= 0:
        raise RouteError(f"{path}: the route has no length")
    return FollowRoute(points, tuple(drum), tuple(traverses), s)
