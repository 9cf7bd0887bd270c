"""What scenario 3 achieved, measured on the plant's truth (not on what navigation believed).

* ``coverage``: the share of the selected windrows' *true* base area that
  passed under the drum: the clear width swept along the true track
  (truth.csv) wherever the drum turned at more than half its nominal speed,
  intersected with the true footprints (sim/plants.py), over their area.
* ``lateral_error_*``: the true position's distance across the detected
  turning line while the machine is on the windrow (between the turning
  line's ends) with the drum turning.
* ``windrows_turned``: the selected windrows the drum went over along at
  least ``TURNED_SHARE`` of their turning line's length.
* ``entries``: when the machine reached each windrow's start tip and left
  its end tip (scenario time), for the figures.
* ``end_errors``: per detected windrow, how far each end of its ridge lies
  from the material's end along the true ridge (signed: + beyond the
  material, - short of it, where the drum would start late or stop early).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import LineString, Polygon

from nav.windrows.geometry import Stationing
from nav.windrows.model import DetectedWindrow
from sim.plants import CompostPlant

DRUM_TURNING_SHARE = 0.5  # of the nominal drum speed
TURNED_SHARE = 0.95


@dataclass
class WindrowPass:
    windrow_id: int
    t_s: np.ndarray  # scenario time of the samples on the windrow
    s_m: np.ndarray  # along the turning line
    lateral_m: np.ndarray  # signed, + left of the turning line
    entry_s: float | None
    exit_s: float | None
    turned_share: float


def _drum_on(drum_rps: np.ndarray, nominal_rps: float) -> np.ndarray:
    return np.asarray(drum_rps) > DRUM_TURNING_SHARE * nominal_rps


def windrow_passes(
    t_s: np.ndarray,
    xy_local: np.ndarray,
    drum_rps: np.ndarray,
    windrows: list[DetectedWindrow],
    origin_xy: tuple[float, float],
    nominal_drum_rps: float,
) -> list[WindrowPass]:
    """Per detected windrow (map coordinates), the truth samples on it."""
    on = _drum_on(drum_rps, nominal_drum_rps)
    out = []
    for w in windrows:
        line = w.turning_line - np.asarray(origin_xy)
        st = Stationing(line, extend_m=1.0)
        s, n = st.project(xy_local, max_distance_m=3.0)
        inside = np.isfinite(s) & (s >= 0.0) & (s <= st.length_m)
        sel = inside & on
        entry = exit_ = None
        if inside.any():
            entry, exit_ = float(t_s[inside][0]), float(t_s[inside][-1])
        covered = 0.0
        if sel.any():
            bins = np.unique(np.floor(s[sel] / 0.25))
            covered = min(1.0, len(bins) * 0.25 / max(st.length_m, 1e-6))
        out.append(WindrowPass(w.id, t_s[sel], s[sel], n[sel], entry, exit_, covered))
    return out


def drum_swath(
    xy_local: np.ndarray, drum_rps: np.ndarray, clear_width_m: float, nominal_drum_rps: float
):
    """The ground the drum went over (shapely), in the plant's local metres."""
    on = _drum_on(drum_rps, nominal_drum_rps)
    parts = []
    edges = np.flatnonzero(np.diff(np.concatenate(([0], on.astype(np.int8), [0]))))
    for a, b in zip(edges[::2], edges[1::2], strict=True):
        pts = xy_local[a:b]
        if len(pts) >= 2 and LineString(pts).length > 0.05:
            parts.append(LineString(pts).buffer(0.5 * clear_width_m, cap_style="flat"))
    return shapely.unary_union(parts) if parts else Polygon()


def coverage(plant: CompostPlant, ids: list[int], swath) -> dict[int, float]:
    """Share of each true windrow footprint inside the swath."""
    out = {}
    for wid in ids:
        fp = plant.windrow(wid).footprint()
        out[wid] = float(fp.intersection(swath).area / fp.area) if fp.area > 0 else 0.0
    return out


def summarise(
    plant: CompostPlant,
    selected: list[int],
    windrows: list[DetectedWindrow],
    t_s: np.ndarray,
    xy_local: np.ndarray,
    drum_rps: np.ndarray,
    clear_width_m: float,
    nominal_drum_rps: float,
) -> tuple[dict, list[WindrowPass]]:
    """The summary.json keys of scenario 3 (and the passes for the figures)."""
    sel_windrows = [w for w in windrows if w.id in selected]
    passes = windrow_passes(
        t_s, xy_local, drum_rps, sel_windrows, plant.origin_xy, nominal_drum_rps
    )
    swath = drum_swath(xy_local, drum_rps, clear_width_m, nominal_drum_rps)
    # Detected ids are numbered as the truth's (sensing.windrow_ids.number_windrows).
    per = coverage(plant, [w.id for w in sel_windrows], swath)
    total_area = sum(plant.windrow(w).footprint().area for w in per)
    covered_area = sum(per[w] * plant.windrow(w).footprint().area for w in per)
    lat = np.concatenate([p.lateral_m for p in passes]) if passes else np.zeros(0)
    turned = [p.windrow_id for p in passes if p.turned_share >= TURNED_SHARE]
    out = {
        "windrows_selected": list(selected),
        "windrows_turned": turned,
        "coverage": covered_area / total_area if total_area > 0 else 0.0,
        "coverage_per_windrow": {str(k): v for k, v in per.items()},
        "lateral_error_max_m": float(np.max(np.abs(lat))) if len(lat) else None,
        "lateral_error_rms_m": float(np.sqrt(np.mean(lat * lat))) if len(lat) else None,
        "windrow_entries": [
            {
                "windrow_id": p.windrow_id,
                "entry_s": p.entry_s,
                "exit_s": p.exit_s,
                "turned_share": p.turned_share,
            }
            for p in passes
        ],
    }
    return out, passes


def end_errors(plant: CompostPlant, windrows: list[DetectedWindrow]) -> dict[str, dict]:
    """Signed error of each detected ridge end along the true ridge, by id
    (ids are the truth's: sensing.windrow_ids.number_windrows). Each detected
    end is compared with the true end it lies nearest (either direction)."""
    out: dict[str, dict] = {}
    o = np.asarray(plant.origin_xy)
    ids = {w.id for w in plant.windrows}
    for w in windrows:
        if w.id not in ids:
            continue
        truth = plant.windrow(w.id)
        st = Stationing(truth.ridge_m(0.1), extend_m=20.0)
        ends = w.ridge[[0, -1], :2] - o
        s, _ = st.project(ends)
        if not np.isfinite(s).all():
            continue
        if abs(s[0]) + abs(s[1] - st.length_m) > abs(s[1]) + abs(s[0] - st.length_m):
            s = s[::-1]  # the detected ridge runs the other way
        start, end = float(-s[0]), float(s[1] - st.length_m)
        out[str(w.id)] = {
            "start_m": round(start, 3),
            "end_m": round(end, 3),
            "start_kind": truth.ends[0].kind,
            "end_kind": truth.ends[1].kind,
        }
    return out
