"""windrows.geojson: what detection found, in the cloud's own coordinates.

A GeoJSON FeatureCollection (RFC 7946 layout; the coordinates are the
cloud's, e.g. UTM metres, not WGS84 degrees, so no ``crs`` is claimed) with
one Feature per windrow: a LineString along the ridge, (x, y, z) with z the
crest height, and the properties ``id``, ``length_m``, ``base_width_m``,
``height_m``, ``volume_m3``, ``confidence``, plus ``start``/``end`` (the
tips), ``turning_line`` and ``turning_line_kind``, ``coverage`` (share of
the base inside the clear width along the turning line), ``base_outline``
(a closed ring) and ``points``. Two foreign members (RFC 7946 section 6.1)
carry the rest: ``obstacles`` (Features with a Polygon outline, ``height_m``
and ``reason``: what stands on the yard and is no windrow) and
``detection`` (counts and stage times).

``read_windrows`` checks a file the route planner is given and says what is
wrong with it; ``write_windrows`` writes through a temporary file.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from nav.windrows.model import DetectedWindrow, Obstacle, WindrowError
from sensing.cloud_io import write_text_atomic

DECIMALS = 4  # 0.1 mm, also on UTM-sized coordinates


def _coords(a: np.ndarray) -> list[list[float]]:
    return [[round(float(v), DECIMALS) for v in row] for row in np.asarray(a)]


def windrows_collection(
    windrows: list[DetectedWindrow], obstacles: list[Obstacle], info: dict | None = None
) -> dict[str, Any]:
    feats = []
    for w in windrows:
        feats.append(
            {
                "type": "Feature",
                "id": w.id,
                "geometry": {"type": "LineString", "coordinates": _coords(w.ridge)},
                "properties": {
                    "id": w.id,
                    "length_m": w.length_m,
                    "base_width_m": w.base_width_m,
                    "height_m": w.height_m,
                    "volume_m3": w.volume_m3,
                    "confidence": w.confidence,
                    "start": _coords(w.start[None, :])[0],
                    "end": _coords(w.end[None, :])[0],
                    "turning_line": _coords(w.turning_line),
                    "turning_line_kind": w.turning_line_kind,
                    "coverage": w.coverage,
                    "base_outline": _coords(w.base_outline),
                    "points": w.points,
                    "figures": w.figures,
                },
            }
        )
    obst = [
        {
            "type": "Feature",
            "geometry": {"type": "Polygon", "coordinates": [_coords(o.outline)]},
            "properties": {"height_m": o.height_m, "reason": o.reason, "points": o.points},
        }
        for o in obstacles
    ]
    return {
        "type": "FeatureCollection",
        "features": feats,
        "obstacles": obst,
        "detection": info or {},
    }


def write_windrows(
    path: str | Path,
    windrows: list[DetectedWindrow],
    obstacles: list[Obstacle],
    info: dict | None = None,
) -> Path:
    data = windrows_collection(windrows, obstacles, info)
    return write_text_atomic(path, json.dumps(data, indent=1) + "\n")


def _array(where: str, value: Any, dims: int, min_len: int) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise WindrowError(f"{where}: expected a list of coordinates") from None
    if a.ndim != 2 or a.shape[1] < dims or len(a) < min_len:
        raise WindrowError(f"{where}: expected at least {min_len} points of {dims} coordinates")
    if not np.isfinite(a).all():
        raise WindrowError(f"{where}: NaN or infinite coordinates")
    return a


def _number(where: str, props: dict, key: str) -> float:
    v = props.get(key)
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise WindrowError(f"{where}.{key}: expected a finite number, got {v!r}")
    return float(v)


def read_windrows(path: str | Path) -> tuple[list[DetectedWindrow], list[Obstacle]]:
    """The windrows and obstacles of a windrows.geojson (WindrowError says what is wrong)."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except OSError as err:
        raise WindrowError(f"cannot read {path}: {err.strerror}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise WindrowError(f"{path}: not valid JSON ({err})") from None
    if not isinstance(data, dict) or data.get("type") != "FeatureCollection":
        raise WindrowError(f"{path}: not a GeoJSON FeatureCollection")
    feats = data.get("features")
    if not isinstance(feats, list):
        raise WindrowError(f"{path}: features: missing")
    out: list[DetectedWindrow] = []
    seen: set[int] = set()
    for i, f in enumerate(feats):
        where = f"{path}: features[{i}]"
        if not isinstance(f, dict):
            raise WindrowError(f"{where}: not a Feature")
        geom, props = f.get("geometry") or {}, f.get("properties") or {}
        if geom.get("type") != "LineString":
            raise WindrowError(f"{where}: geometry must be the ridge LineString")
        wid = props.get("id")
        if isinstance(wid, bool) or not isinstance(wid, int) or wid < 1:
            raise WindrowError(f"{where}.properties.id: expected a positive integer, got {wid!r}")
        if wid in seen:
            raise WindrowError(f"{where}.properties.id: {wid} appears twice")
        seen.add(wid)
        ridge = _array(f"{where}.geometry", geom.get("coordinates"), 2, 2)
        if ridge.shape[1] == 2:
            ridge = np.column_stack([ridge, np.zeros(len(ridge))])
        p = f"{where}.properties"
        out.append(
            DetectedWindrow(
                id=wid,
                ridge=ridge[:, :3],
                base_outline=_array(f"{p}.base_outline", props.get("base_outline"), 2, 4)[:, :2],
                turning_line=_array(f"{p}.turning_line", props.get("turning_line"), 2, 2)[:, :2],
                turning_line_kind=str(props.get("turning_line_kind", "straight")),
                coverage=_number(p, props, "coverage"),
                length_m=_number(p, props, "length_m"),
                base_width_m=_number(p, props, "base_width_m"),
                height_m=_number(p, props, "height_m"),
                volume_m3=_number(p, props, "volume_m3"),
                confidence=_number(p, props, "confidence"),
                points=int(props.get("points", 0) or 0),
                figures=dict(props.get("figures") or {}),
            )
        )
    if not out:
        raise WindrowError(f"{path}: holds no windrow")
    obstacles = []
    for i, f in enumerate(data.get("obstacles") or []):
        where = f"{path}: obstacles[{i}]"
        geom = (f or {}).get("geometry") or {}
        if geom.get("type") != "Polygon" or not geom.get("coordinates"):
            raise WindrowError(f"{where}: expected a Polygon")
        ring = _array(f"{where}.geometry", geom["coordinates"][0], 2, 4)[:, :2]
        props = (f or {}).get("properties") or {}
        obstacles.append(
            Obstacle(
                ring,
                float(props.get("height_m", 0.0)),
                str(props.get("reason", "")),
                int(props.get("points", 0)),
            )
        )
    return sorted(out, key=lambda w: w.id), obstacles
