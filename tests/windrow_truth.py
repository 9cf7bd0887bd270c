"""Compare detected windrows with a synthetic plant's ground truth (for the tests and sweeps).

Matching is by geometry, not by id: each truth windrow takes the detected
windrow whose ridge lies nearest its own (mean distance); the ids are then
checked separately. Lateral error: the offset of each detected ridge vertex
across the truth ridge (the truth ridge extended straight beyond its tips,
so an end that is long or short counts in the endpoint error, not here),
where the windrow has a crest: a gap in a windrow (and the caps either side
of it) has none to measure, and is left out.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bench.truth_windrows import windrows_from_truth  # noqa: F401 - re-exported
from nav.windrows.geometry import Stationing


@dataclass
class Match:
    truth_id: int
    detected_id: int | None
    lateral_rms_m: float
    lateral_max_m: float
    start_error_m: float
    end_error_m: float
    # Along the truth ridge, signed: + the detected end lies beyond the
    # material's end (outside), - inside it (the drum would start late / stop early).
    start_along_m: float = float("nan")
    end_along_m: float = float("nan")


def compare(truth: dict, detected: list) -> tuple[list[Match], list[int]]:
    """(one Match per truth windrow, ids of detected windrows matching no truth)."""
    used: set[int] = set()
    matches = []
    for tw in sorted(truth["windrows"], key=lambda w: w["id"]):
        ridge = np.asarray(tw["ridge"])[:, :2]
        st = Stationing(ridge, extend_m=20.0)
        best, best_d = None, np.inf
        for dw in detected:
            s, n = st.project(dw.ridge[:, :2], max_distance_m=5.0)
            if not np.isfinite(n).all():
                continue
            d = float(np.mean(np.abs(n)))
            inside = (s > 0) & (s < st.length_m)
            if inside.mean() > 0.5 and d < best_d:
                best, best_d = dw, d
        if best is None or best_d > 1.0:
            matches.append(Match(tw["id"], None, np.inf, np.inf, np.inf, np.inf))
            continue
        used.add(best.id)
        s, n = st.project(best.ridge[:, :2])
        half = 0.5 * tw["base_width_m"]
        crest = np.ones(len(s), dtype=bool)
        for g0, g1 in tw.get("gaps", []):  # crest stations; the ridge starts a half base earlier
            crest &= ~((s > g0) & (s < g1 + 2 * half))
        n = n[crest]
        a, b = np.asarray(tw["start"]), np.asarray(tw["end"])
        e_same = (np.hypot(*(best.start - a)), np.hypot(*(best.end - b)))
        e_flip = (np.hypot(*(best.start - b)), np.hypot(*(best.end - a)))
        flip = sum(e_same) > sum(e_flip)
        e = (e_flip[1], e_flip[0]) if flip else e_same  # the truth's start first
        ridge_pts = best.ridge[:, :2][::-1] if flip else best.ridge[:, :2]
        s_ends, _ = st.project(ridge_pts[[0, -1]])
        along = (float(-s_ends[0]), float(s_ends[1] - st.length_m))
        matches.append(
            Match(
                tw["id"],
                best.id,
                float(np.sqrt(np.mean(n * n))),
                float(np.max(np.abs(n))),
                float(e[0]),
                float(e[1]),
                along[0],
                along[1],
            )
        )
    false = [dw.id for dw in detected if dw.id not in used]
    return matches, false
