"""The crest of one windrow as a smooth polyline, its tips, base edges and figures.

Input: the windrow's points (local x, y and height above the ground) and a
provisional centreline. Two passes, each against the previous pass's line:

* **Crest per slice** (0.5 m along the line): the top band of the slice
  (heights above 60 % of its 98th percentile) is fitted with a parabola
  across the line, h = a + b n + c n^2; the apex -b / 2c is the crest if the
  parabola opens downwards, the apex lies inside the band and points lie on
  both sides of it (an occluded flank cannot pull a one-sided fit). Robust:
  one refit without the points beyond 3 sigma.
* **Smooth line**: the apex offsets n*(s) through a cubic smoothing spline
  (scipy ``make_smoothing_spline``, its penalty chosen by generalised
  cross-validation), weighted by the points behind each apex; holes and
  gaps in the data are bridged by the spline.
* **Tips** (``material_end``): where the material ends, i.e. where the height
  above the local ground along the crest line (extended straight beyond the
  last full section) falls to the ground's own noise floor, not where it
  falls below a share of the crest: a pile that tapers over its last metres
  to a low lip ends at the lip. An end in an occlusion hole (no points) is
  the visible taper extrapolated to the floor, no farther than where the
  ground is seen again. The ridge runs tip to tip.
* **Base edges** per slice: each flank's foot (heights 5-50 % of the slice's)
  fitted with a line and extrapolated to zero height; a flank without points
  is mirrored from the other one about the crest.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import make_smoothing_spline
from scipy.ndimage import median_filter

from nav.windrows.geometry import Stationing, arc_length, resample

SLICE_M = 0.5
FULL_SECTION = 0.8  # share of the median crest height that makes a full section
EDGE_SLICE_M = 1.0
BRIDGE_M = 2.0  # crest sections farther apart than this are bridged straight
END_SEARCH_M = 6.0  # an end is looked for this far beyond the last full section
END_BAND_M = 0.45  # the crest band (|n| below this) whose height says where the material is
END_MIN_SLICE_POINTS = 10
END_RUN_M = 0.3  # this much below the floor after the crossing: the material has ended
# The noise floor: the ground grid itself is off by up to ~3 cm under and
# beside a windrow (roughness it cannot follow), so a height below this is ground.
END_FLOOR_M = 0.045
HOLE_M = 0.4  # no band points over this much at the crossing: the end lies in a hole


@dataclass(frozen=True)
class RidgeFit:
    ridge_xy: np.ndarray  # (K, 2) local, tip to tip
    ridge_h: np.ndarray  # (K,) crest height above the ground
    left_xy: np.ndarray  # (J, 2) base edge, + n side, start to end
    right_xy: np.ndarray
    outline_xy: np.ndarray  # (L, 2) closed ring: right edge, end cap, left edge, start cap
    base_width_m: float
    height_m: float
    support: float  # share of slices along the crest with an accepted apex
    apex_rms_m: float  # scatter of the apexes about the smooth line
    fit_rms_m: float  # median residual of the parabola fits
    slices: int


def _apex(n: np.ndarray, h: np.ndarray) -> tuple[float, float, float, int] | None:
    """(n*, h*, residual rms, points) of a slice's top band, or None."""
    if len(h) < 12:
        return None
    top_h = float(np.percentile(h, 98))
    band = h >= 0.6 * top_h
    nb, hb = n[band], h[band]
    if len(hb) < 8:
        return None
    for _ in range(2):
        a = np.column_stack([np.ones_like(nb), nb, nb * nb])
        coef, *_ = np.linalg.lstsq(a, hb, rcond=None)
        r = hb - a @ coef
        sigma = float(np.sqrt(np.mean(r * r)))
        keep = np.abs(r) <= 3.0 * sigma + 1e-6
        if keep.all():
            break
        nb, hb = nb[keep], hb[keep]
        if len(hb) < 8:
            return None
    c0, c1, c2 = coef
    if c2 >= -1e-3:
        return None
    n_star = -c1 / (2.0 * c2)
    if not (nb.min() < n_star < nb.max()):
        return None
    left, right = np.count_nonzero(nb > n_star), np.count_nonzero(nb < n_star)
    if min(left, right) < 0.15 * len(nb):
        return None
    return float(n_star), float(c0 - c1 * c1 / (4.0 * c2)), sigma, int(len(nb))


def _crest_offsets(a: np.ndarray, s: np.ndarray, rough: bool = False) -> np.ndarray:
    """The smooth crest offset at stations ``s`` from the apexes ``a`` (s, n, h, rms, points).

    Each run of apexes without a stretch longer than ``BRIDGE_M`` between
    them gets its own smoothing spline; across such a stretch (a gap, a
    hole: nothing to follow) the crest runs straight from one run's end to
    the next one's start, and neither spline swings into it."""
    if rough:
        return np.interp(s, a[:, 0], median_filter(a[:, 1], size=9, mode="nearest"))
    breaks = np.flatnonzero(np.diff(a[:, 0]) > BRIDGE_M) + 1
    runs = np.split(np.arange(len(a)), breaks)
    knots_s, knots_n = [], []
    out = np.full(len(s), np.nan)
    for run in runs:
        r = a[run]
        if len(r) >= 5:
            fit = make_smoothing_spline(r[:, 0], r[:, 1], w=np.sqrt(r[:, 4]))
        else:
            coef = np.polyfit(r[:, 0], r[:, 1], 1) if len(r) >= 2 else np.array([0.0, r[0, 1]])

            def fit(x, coef=coef):
                return np.polyval(coef, x)

        inside = (s >= r[0, 0]) & (s <= r[-1, 0])
        out[inside] = fit(s[inside])
        ends = np.array([r[0, 0], r[-1, 0]])
        knots_s += list(ends)
        knots_n += list(fit(ends))
    gaps = ~np.isfinite(out)
    out[gaps] = np.interp(s[gaps], knots_s, knots_n)
    return out


def _edge(n: np.ndarray, h: np.ndarray, top: float, side: float) -> float | None:
    """Where one flank's foot reaches zero height (n), or None."""
    sel = (h > 0.05 * top) & (h < 0.5 * top)
    if np.count_nonzero(sel) < 4:
        return None
    nn, hh = n[sel], h[sel]
    a = np.column_stack([np.ones_like(nn), nn])
    (c0, c1), *_ = np.linalg.lstsq(a, hh, rcond=None)
    if c1 * side >= -1e-3:  # the flank must fall away from the crest
        return None
    return float(-c0 / c1)


def _groups(idx: np.ndarray, n_bins: int) -> list[np.ndarray]:
    order = np.argsort(idx, kind="stable")
    bounds = np.searchsorted(idx[order], np.arange(n_bins + 1))
    return [order[bounds[i] : bounds[i + 1]] for i in range(n_bins)]


def fit_ridge(
    xy: np.ndarray,
    h: np.ndarray,
    centreline: np.ndarray,
    passes: int = 2,
    ground_xy: np.ndarray | None = None,
    ground_h: np.ndarray | None = None,
) -> RidgeFit:
    """The ridge of one windrow's points (local xy, height above ground).

    ``ground_xy``/``ground_h``: the ground points around it (not the
    windrow's); where the compost ends they say so, which pins the tips
    down when the caps have few points."""
    line = resample(centreline)
    for k in range(passes + 1):
        st = Stationing(line, extend_m=END_SEARCH_M + 2.0)
        s, n = st.project(xy, max_distance_m=4.0)
        ok = np.isfinite(s)
        s, n, hh = s[ok], n[ok], h[ok]
        s0, s1 = float(s.min()), float(s.max())
        n_bins = max(1, int(np.ceil((s1 - s0) / SLICE_M)))
        idx = np.minimum(((s - s0) / SLICE_M).astype(np.int64), n_bins - 1)
        apexes = []
        for j, g in enumerate(_groups(idx, n_bins)):
            fit = _apex(n[g], hh[g])
            if fit is not None:
                apexes.append((s0 + (j + 0.5) * SLICE_M, *fit))
        if len(apexes) < 5:
            raise ValueError("too few crest sections to fit a ridge")
        if k == passes:
            break  # the last pass only measures the apexes against the final line
        a = np.array(apexes)
        a = a[a[:, 2] >= FULL_SECTION * np.median(a[:, 2])]  # the caps' apexes wander
        if len(a) < 5:
            raise ValueError("too few full crest sections to fit a ridge")
        s_fit = np.arange(a[0, 0], a[-1, 0] + 1e-9, 0.25)
        # The first pass only needs a frame to slice in: a running median of
        # the apexes; the smoothing spline (generalised cross-validation) after.
        line = st.point(s_fit, _crest_offsets(a, s_fit, rough=k == 0))
    a = np.array(apexes)  # (s, n*, h*, rms, points) on the final line: n* ~ 0
    crest_s = arc_length(st.line)
    height_m = float(np.median(a[:, 2]))
    # Tips: where the material ends (the points around the ends, windrow and ground).
    if ground_xy is not None and len(ground_xy):
        gs, gn = st.project(ground_xy, max_distance_m=6.0)
        gok = np.isfinite(gs)
        context = (gs[gok], gn[gok], np.asarray(ground_h, dtype=float)[gok])
    else:
        context = (s, n, hh)
    half = _half_width(n, hh, s, float(a[0, 0]), float(a[-1, 0]))
    tip0 = material_end(*context, float(a[0, 0]), -1.0, half)
    tip1 = material_end(*context, float(a[-1, 0]), +1.0, half)
    # Without a fit: the third outermost point near the crest line.
    crest_band = np.sort(s[np.abs(n) < 0.5])
    if tip0 is None:
        tip0 = float(crest_band[min(2, len(crest_band) - 1)])
    if tip1 is None:
        tip1 = float(crest_band[max(-3, -len(crest_band))])
    # The ridge: the smooth line between the apexes, straight beyond to the tips.
    inner = (crest_s > tip0) & (crest_s < tip1)
    sr = np.concatenate(([tip0], crest_s[inner][::2], [tip1]))
    ridge_xy = st.point(sr)
    # Crest height: the apex heights inside, falling linearly to 0 at the tips.
    sa, ha = a[:, 0], a[:, 2]
    ridge_h = np.interp(sr, sa, ha)
    first, last = sa[0], sa[-1]
    ridge_h = np.where(sr < first, ha[0] * (sr - tip0) / max(first - tip0, 1e-6), ridge_h)
    ridge_h = np.where(sr > last, ha[-1] * (tip1 - sr) / max(tip1 - last, 1e-6), ridge_h)
    ridge_h = np.clip(ridge_h, 0.0, None)
    # Base edges per section (1 m: a flank's foot needs a few points) along the final line.
    n_bins = max(1, int(np.ceil((tip1 - tip0) / EDGE_SLICE_M)))
    sel = (s >= tip0) & (s <= tip1)
    idx = np.minimum(((s[sel] - tip0) / EDGE_SLICE_M).astype(np.int64), n_bins - 1)
    ns, hs = n[sel], hh[sel]
    rows = []
    for k, g in enumerate(_groups(idx, n_bins)):
        if len(g) < 10:
            continue
        top = float(np.percentile(hs[g], 98))
        if top < FULL_SECTION * height_m:
            continue  # a cap (or a gap): the outline runs straight to the tips
        lft = _edge(ns[g][ns[g] > 0], hs[g][ns[g] > 0], top, +1.0)
        rgt = _edge(ns[g][ns[g] < 0], hs[g][ns[g] < 0], top, -1.0)
        if lft is None and rgt is None:
            continue
        if lft is None:
            lft = -rgt  # type: ignore[operator]
        if rgt is None:
            rgt = -lft
        rows.append((tip0 + (k + 0.5) * EDGE_SLICE_M, lft, rgt))
    if len(rows) < 3:
        raise ValueError("too few sections with a base edge")
    e = np.array(rows)
    # A flank's foot fitted on a handful of points can be far off: each edge is
    # replaced by the median of its neighbours where it strays from it by more
    # than 0.3 m, then smoothed a little.
    for col in (1, 2):
        med = median_filter(e[:, col], size=5, mode="nearest")
        bad = (np.abs(e[:, col] - med) > 0.3) | (np.abs(e[:, col] - np.median(e[:, col])) > 0.5)
        if bad.all():
            raise ValueError("no consistent base edge")
        e[:, col] = np.where(bad, np.interp(e[:, 0], e[~bad, 0], e[~bad, col]), e[:, col])
    ker = np.ones(3) / 3.0
    lf = np.convolve(np.pad(e[:, 1], 1, mode="edge"), ker, mode="valid")
    rt = np.convolve(np.pad(e[:, 2], 1, mode="edge"), ker, mode="valid")
    widths = lf - rt
    # The caps: half ellipses from the last sections' edges round the tips.
    theta = np.linspace(0.0, np.pi, 13)[1:-1]

    def cap(k: int, tip: float) -> tuple[np.ndarray, np.ndarray]:
        mid, half = 0.5 * (lf[k] + rt[k]), 0.5 * (lf[k] - rt[k])
        return e[k, 0] + (tip - e[k, 0]) * np.sin(theta), mid + half * np.cos(theta)

    # The ring runs along the right edge, round the end cap from right to left,
    # back along the left edge and round the start cap from left to right (a
    # cap drawn the other way round crosses the edges, and the outline then
    # lost its caps to make_valid).
    s_end, n_end = cap(-1, tip1)  # left edge round to the right edge
    s_beg, n_beg = cap(0, tip0)
    left_xy = st.point(e[:, 0], lf)
    right_xy = st.point(e[:, 0], rt)
    end_cap = st.point(s_end[::-1], n_end[::-1])  # right edge round to the left edge
    start_cap = st.point(s_beg, n_beg)  # left edge round to the right edge
    fit_rms = float(np.median(a[:, 3]))
    span = max(a[-1, 0] - a[0, 0], SLICE_M)
    support = min(1.0, len(a) * SLICE_M / span)
    apex_rms = float(np.sqrt(np.mean(a[:, 1] ** 2)))
    return RidgeFit(
        ridge_xy=ridge_xy,
        ridge_h=ridge_h,
        left_xy=left_xy,
        right_xy=right_xy,
        outline_xy=np.vstack([right_xy, end_cap, left_xy[::-1], start_cap, right_xy[:1]]),
        base_width_m=float(np.median(widths)),
        height_m=height_m,
        support=support,
        apex_rms_m=apex_rms,
        fit_rms_m=fit_rms,
        slices=len(a),
    )


def _half_width(n: np.ndarray, h: np.ndarray, s: np.ndarray, s0: float, s1: float) -> float:
    """The base's half width over the full sections (the flanks' 5 % height), for the ends."""
    inner = (s >= s0) & (s <= s1)
    r = np.abs(n[inner])
    hh = h[inner]
    top = float(np.percentile(hh, 98)) if len(hh) else 0.0
    sel = hh > 0.05 * top
    if np.count_nonzero(sel) < 20:
        return 1.4
    return float(np.clip(np.percentile(r[sel], 98), 0.8, 2.5))


def _noise(h: np.ndarray) -> tuple[float, float]:
    """(offset, sigma) of ground heights: median and 1.4826 MAD, sigma at least 1 cm."""
    if len(h) < 20:
        return 0.0, 0.02
    med = float(np.median(h))
    return med, max(0.01, 1.4826 * float(np.median(np.abs(h - med))))


def material_end(
    s: np.ndarray,
    n: np.ndarray,
    h: np.ndarray,
    s_full: float,
    side: float,
    half_width_m: float,
) -> float | None:
    """Station where the material ends beyond the last full section ``s_full``
    (``side`` -1 at the start, +1 at the end), from the points around the end
    (windrow and ground: s, n along the crest line, h above the ground grid).

    The local ground's offset and noise come from the points beside the end
    (the lane, beyond the base edge). Along the crest band (|n| <
    ``END_BAND_M``) the median height per slice falls outwards; the end is
    where it reaches the noise floor (2 sigma of the ground, at least
    ``END_FLOOR_M``) and stays there: located to the point by the best split between
    band points above and below the floor, then moved on by the floor's
    height over the taper's slope (a ramp reaches zero a little beyond where
    it crosses the floor). An end in a hole (slices without points) is the
    visible taper extrapolated to the floor, no farther than the ground seen
    again. None when there are too few points."""
    d = (s - s_full) * side
    beside = (
        (d > -3.0)
        & (d < 4.0)
        & (np.abs(n) > half_width_m + 0.3)
        & (np.abs(n) < half_width_m + 0.9)
        & (np.abs(h) < 0.15)
    )
    offset, sigma = _noise(h[beside])
    floor = max(END_FLOOR_M, 2.0 * sigma)
    band = (np.abs(n) < min(END_BAND_M, 0.4 * half_width_m)) & (d > -2.0) & (d < END_SEARCH_M)
    db, hb = d[band], h[band] - offset
    if len(db) < 4 * END_MIN_SLICE_POINTS:
        return None
    width = 2.0 * min(END_BAND_M, 0.4 * half_width_m)
    inner = np.count_nonzero(db < 0.0)
    density = inner / (2.0 * width) if inner else len(db) / ((END_SEARCH_M + 2.0) * width)
    step = float(np.clip(END_MIN_SLICE_POINTS / max(density * width, 1e-6), 0.1, 0.5))
    edges = np.arange(-1.0, END_SEARCH_M + step, step)
    k = np.digitize(db, edges) - 1
    m = len(edges) - 1
    valid = (k >= 0) & (k < m)
    order = np.argsort(k[valid], kind="stable")
    kk, hv = k[valid][order], hb[valid][order]
    bounds = np.searchsorted(kk, np.arange(m + 1))
    med = np.full(m, np.nan)
    for j in range(m):
        if bounds[j + 1] - bounds[j] >= 3:
            med[j] = float(np.median(hv[bounds[j] : bounds[j + 1]]))
    centre = edges[:-1] + 0.5 * step
    start = int(np.searchsorted(centre, 0.0))
    run = max(1, int(round(END_RUN_M / step)))
    last_above = None  # index of the last slice above the floor, seen before the end
    below_at = None
    j = start
    while j < m:
        if np.isfinite(med[j]) and med[j] >= floor:
            last_above = j
            j += 1
            continue
        if np.isfinite(med[j]):  # below: has the material ended?
            ahead = med[j : j + run]
            if np.all(~np.isfinite(ahead) | (ahead < floor)) and np.isfinite(ahead).any():
                below_at = j
                break
            j += 1
            continue
        j += 1  # no points: a hole
    if last_above is None:
        last_above = max(start - 1, 0)
    if below_at is None:
        return float(s_full + side * centre[last_above])
    # The crossing, to the point: the split that best separates band points
    # above the floor (before it) from those below (after it).
    lo, hi = centre[last_above] - step, edges[min(below_at + run, m)]
    near = (db >= lo) & (db <= hi)
    dn, hn = db[near], hb[near]
    o = np.argsort(dn)
    dn, hn = dn[o], hn[o]
    above = hn >= floor
    good_before = np.concatenate(([0], np.cumsum(above)))
    good_after = np.concatenate((np.cumsum((~above)[::-1])[::-1], [0]))
    i = int(np.clip(np.argmax(good_before + good_after), 1, len(dn) - 1))
    last, first = float(dn[i - 1]), float(dn[i])
    # The taper before the end: height against distance, the points above the floor.
    ramp = (db > last - 1.0) & (db <= last) & (hb >= floor)
    slope = None
    if np.count_nonzero(ramp) >= 3:
        g, c0 = np.polyfit(db[ramp], hb[ramp], 1)
        slope = (float(g), float(c0)) if g < -1e-3 else None
    if first - last > HOLE_M:
        # No points between: the end is hidden (an occlusion hole). The visible
        # taper extrapolated to the ground, no farther than the ground seen again.
        e = -slope[1] / slope[0] if slope else 0.5 * (last + first)
        return float(s_full + side * float(np.clip(e, last, first)))
    e = 0.5 * (last + first)
    if slope:  # a ramp crosses the floor a little before it reaches the ground
        e += min(floor / -slope[0], 0.25)
    return float(s_full + side * e)
    # The crossing, to the point: the split that best separates band points above
    # the floor (before) from those below (after) around it.
    lo, hi = centre[last_above] - step, centre[below_at] + step
    near = (db >= lo) & (db <= hi)
    dn, above = db[near], hb[near] >= floor
    if len(dn) >= 6:
        o = np.argsort(dn)
        dn, above = dn[o], above[o]
        # agreement(i): above before the split, below after it
        good_before = np.concatenate(([0], np.cumsum(above)))
        good_after = np.concatenate((np.cumsum((~above)[::-1])[::-1], [0]))
        i = int(np.argmax(good_before + good_after))
        e = dn[i - 1] if i > 0 else dn[0]
        if 0 < i < len(dn):
            e = 0.5 * (dn[i - 1] + dn[i])
    else:
        v1, v2 = med[last_above], med[below_at]
        f = (v1 - floor) / max(v1 - v2, 1e-6)
        e = centre[last_above] + f * (centre[below_at] - centre[last_above])
    # A ramp crosses the floor a little before it reaches the ground.
    ramp = (centre <= centre[last_above]) & (centre > centre[last_above] - 0.8) & np.isfinite(med)
    if np.count_nonzero(ramp) >= 3:
        g = float(np.polyfit(centre[ramp], med[ramp], 1)[0])
        if g < -1e-3:
            e += min(floor / -g, 0.25)
    return float(s_full + side * e)
