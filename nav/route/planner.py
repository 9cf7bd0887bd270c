"""The route through the selected windrows (the paper's 2.3.4, with turns that fit).

For each selected windrow and each way through it (either direction is
allowed) a *pass*: the alignment lead-in (``lead_in_m`` straight, in line
with the turning line, the drum spinning up: the paper's fig. 20), the
traverse along the turning line with the drum on (tip to tip: the turning
line runs where the material runs, nav/windrows/ridge.py), the lead-out
(``lead_out_m`` straight beyond the tip, the drum still on, so the
material's last decimetres are turned at full drum speed) and the rest of
the run-out (``run_out_m`` in all, straight, while the drum ramps down). A pass
whose lead-in, traverse or run-out would touch another windrow, a
structure, a detected obstacle or the boundary is refused (the error says
which). Between passes, from the start and to the parking position: the
shortest free Dubins path at the least turning radius, else a hybrid A*
search around the obstacles (nav/route/search.py); every windrow, selected
or not, is an obstacle for these connections, so no turn crosses compost.

Order: as given, each windrow's direction chosen for the shortest total
(dynamic programming over the two directions), or ``optimal``: the order
and the directions together (Held-Karp over the passes, up to 10
windrows), as Fields2Cover's route planner orders swaths. Connection costs
are found lazily: the obstacle-free Dubins length is a lower bound; the
best order by the bounds is planned for real, its connections' true
lengths replace the bounds, and this repeats until the best order's costs
are all true ones, so the result is optimal without planning every pair.

The final route is checked exactly (shapely, nav/route/collision.py):
``check_route`` lists every segment that touches what it must not, and
the largest curvature.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from shapely.affinity import translate
from shapely.geometry import Point, Polygon

from nav.route.collision import BOUNDARY, Footprint, FreeSpace, collisions
from nav.route.dubins import shortest
from nav.route.search import hybrid_astar, path_length
from nav.route.site import RouteError
from nav.windrows.model import DetectedWindrow

SPACING_M = 0.1
MAX_OPTIMAL = 10


@dataclass(frozen=True)
class RouteParams:
    min_turn_radius_m: float = 4.0
    lead_in_m: float = 6.0
    run_out_m: float = 4.0
    lead_out_m: float = 1.0  # of the run-out, with the drum still on
    clearance_m: float = 0.3
    length_m: float = 5.0
    outer_width_m: float = 4.4
    clear_width_m: float = 3.6

    @property
    def footprint(self) -> Footprint:
        return Footprint(self.length_m, self.outer_width_m, self.clearance_m)


@dataclass
class Segment:
    kind: str  # approach | lead_in | windrow | lead_out | run_out | turn | park
    poses: np.ndarray  # (N, 3) local x, y, yaw
    drum: bool
    windrow_id: int | None = None
    reverse: bool = False  # through the windrow against its ridge's direction

    @property
    def length_m(self) -> float:
        return path_length(self.poses)


@dataclass
class Pass:
    windrow_id: int
    reverse: bool
    lead_in: np.ndarray
    traverse: np.ndarray
    run_out: np.ndarray  # the whole straight beyond the tip (lead-out first)
    lead_out_m: float = 0.0

    def split_run_out(self) -> tuple[np.ndarray, np.ndarray]:
        """(lead-out with the drum on, the rest of the run-out with it off)."""
        s = np.concatenate(([0.0], np.cumsum(np.hypot(*np.diff(self.run_out[:, :2], axis=0).T))))
        k = int(np.clip(np.searchsorted(s, self.lead_out_m - 1e-9), 1, len(s) - 2))
        return self.run_out[: k + 1], self.run_out[k:]

    @property
    def entry(self) -> tuple[float, float, float]:
        return tuple(map(float, self.lead_in[0]))  # type: ignore[return-value]

    @property
    def exit(self) -> tuple[float, float, float]:
        return tuple(map(float, self.run_out[-1]))  # type: ignore[return-value]

    @property
    def label(self) -> str:
        return f"windrow {self.windrow_id} {'reversed' if self.reverse else 'forward'}"


@dataclass
class Route:
    segments: list[Segment]
    order: list[tuple[int, bool]]  # (windrow id, reversed)
    origin_xy: tuple[float, float]  # local (0, 0) in map coordinates
    params: RouteParams
    info: dict = field(default_factory=dict)

    @property
    def length_m(self) -> float:
        return float(sum(s.length_m for s in self.segments))

    def poses(self) -> np.ndarray:
        """All segments joined (local), the joints not repeated."""
        parts = [self.segments[0].poses] + [s.poses[1:] for s in self.segments[1:]]
        return np.vstack(parts)


def _line(a: np.ndarray, heading: float, length: float, backwards: bool = False) -> np.ndarray:
    """Straight poses of ``length`` ending (``backwards``) or starting at ``a``."""
    n = max(2, int(math.ceil(length / SPACING_M)) + 1)
    d = np.linspace(-length, 0.0, n) if backwards else np.linspace(0.0, length, n)
    return np.column_stack(
        [a[0] + d * math.cos(heading), a[1] + d * math.sin(heading), np.full(n, heading)]
    )


def _poses_along(points: np.ndarray) -> np.ndarray:
    from nav.windrows.geometry import resample

    pts = resample(points, SPACING_M)
    d = np.gradient(pts, axis=0)
    return np.column_stack([pts, np.arctan2(d[:, 1], d[:, 0])])


def make_pass(w: DetectedWindrow, reverse: bool, params: RouteParams, origin: np.ndarray) -> Pass:
    line = w.turning_line - origin
    if reverse:
        line = line[::-1]
    traverse = _poses_along(line)
    lead = _line(traverse[0, :2], float(traverse[0, 2]), params.lead_in_m, backwards=True)
    run = _line(traverse[-1, :2], float(traverse[-1, 2]), params.run_out_m)
    lead_out = float(np.clip(params.lead_out_m, 0.0, params.run_out_m - SPACING_M))
    return Pass(w.id, reverse, lead, traverse, run, lead_out)


def _obstacles(
    windrows: Sequence[DetectedWindrow],
    site_obstacles: Sequence[tuple[str, Polygon]],
    origin: np.ndarray,
    except_id: int | None = None,
) -> list[tuple[str, Polygon]]:
    out = [
        (f"windrow {w.id}", Polygon(w.base_outline - origin)) for w in windrows if w.id != except_id
    ]
    for name, poly in site_obstacles:  # holes kept: a pen is a ring, not a block
        out.append((name, translate(poly, -origin[0], -origin[1])))
    return out


def plan_route(
    windrows: Sequence[DetectedWindrow],
    select: Sequence[int],
    start: tuple[float, float, float],
    boundary: Polygon,
    site_obstacles: Sequence[tuple[str, Polygon]] = (),
    park: tuple[float, float, float] | None = None,
    order: str = "given",
    params: RouteParams | None = None,
    progress: Callable[[str], None] | None = None,
) -> Route:
    """The route (map coordinates in and out; local inside). RouteError names what blocks it."""
    p = params or RouteParams()
    say = progress or (lambda _m: None)
    by_id = {w.id: w for w in windrows}
    missing = [i for i in select if i not in by_id]
    if missing:
        have = ", ".join(str(i) for i in sorted(by_id))
        raise RouteError(
            f"--select: windrow {', '.join(map(str, missing))} does not exist (the map has {have})"
        )
    if len(set(select)) != len(select):
        raise RouteError("--select: a windrow is named twice")
    if not select:
        raise RouteError("--select: name at least one windrow")
    if order not in ("given", "optimal"):
        raise RouteError(f"--order: 'given' or 'optimal', got {order!r}")
    if order == "optimal" and len(select) > MAX_OPTIMAL:
        raise RouteError(f"--order optimal: at most {MAX_OPTIMAL} windrows (use the given order)")
    if boundary.geom_type == "MultiPolygon":  # the part the turner stands in
        parts = [g for g in boundary.geoms if g.contains(Point(start[:2]))]
        if not parts:
            raise RouteError(
                f"the start pose ({start[0]:.2f}, {start[1]:.2f}) is outside the boundary"
            )
        boundary = parts[0]
    origin = np.round(np.asarray(windrows[0].ridge[0, :2]))
    local_boundary = translate(boundary, -origin[0], -origin[1])
    fp = p.footprint
    all_obst = _obstacles(windrows, site_obstacles, origin)
    say("free space")
    free = FreeSpace(local_boundary, all_obst, fp)
    s_pose = (start[0] - origin[0], start[1] - origin[1], start[2])
    if not local_boundary.contains(Polygon(fp.rectangles(np.array([s_pose]))[0])):
        raise RouteError(f"the start pose ({start[0]:.2f}, {start[1]:.2f}) is outside the boundary")
    if not free.free(np.array([s_pose])):
        raise RouteError(
            f"the start pose ({start[0]:.2f}, {start[1]:.2f}) leaves no room: the turner "
            f"there touches {', '.join(free.blockers(np.array([s_pose]))) or 'an obstacle'}"
        )
    p_pose = None
    if park is not None:
        p_pose = (park[0] - origin[0], park[1] - origin[1], park[2])
        if not free.free(np.array([p_pose])):
            raise RouteError(
                f"the parking pose ({park[0]:.2f}, {park[1]:.2f}) leaves no room: the turner "
                f"there touches {', '.join(free.blockers(np.array([p_pose]))) or 'the boundary'}"
            )
    # Passes, both ways, checked exactly.
    passes: dict[tuple[int, bool], Pass] = {}
    for wid in select:
        w = by_id[wid]
        others = _obstacles(windrows, site_obstacles, origin, except_id=wid)
        why = []
        for rev in (False, True):
            ps = make_pass(w, rev, p, origin)
            bad = []
            for part, poses in (
                ("lead-in", ps.lead_in),
                ("run-out", ps.run_out),
                ("traverse", ps.traverse),
            ):
                hits = collisions(poses, fp, local_boundary, others)
                if hits:
                    bad.append(f"its {part} touches {' and '.join(hits)}")
            if not free.free(ps.lead_in[:1]) or not free.free(ps.run_out[-1:]):
                ends = free.blockers(np.vstack([ps.lead_in[:1], ps.run_out[-1:]]))
                bad.append(f"no room to turn at its ends ({', '.join(ends) or 'too close'})")
            if bad:
                way = "against" if rev else "along"
                why.append(f"{way} its ridge {'; '.join(bad)}")
            else:
                passes[(wid, rev)] = ps
        if (wid, False) not in passes and (wid, True) not in passes:
            raise RouteError(f"windrow {wid} cannot be turned: {' / '.join(why)}")
    # Connections, lazily.
    cache: dict[tuple, np.ndarray | None] = {}

    def bound(a: tuple, b: tuple) -> float:
        return shortest(a, b, p.min_turn_radius_m).length_m

    def connect(a: tuple, b: tuple) -> np.ndarray | None:
        key = (tuple(np.round(a, 6)), tuple(np.round(b, 6)))
        if key not in cache:
            cache[key] = hybrid_astar(a, b, p.min_turn_radius_m, free)
        return cache[key]

    def true_cost(a: tuple, b: tuple) -> float | None:
        key = (tuple(np.round(a, 6)), tuple(np.round(b, 6)))
        if key not in cache:
            return None
        path = cache[key]
        return math.inf if path is None else path_length(path)

    def cost(a: tuple, b: tuple) -> float:
        c = true_cost(a, b)
        return bound(a, b) if c is None else c

    states = [k for k in passes]

    def solve() -> tuple[float, list[tuple[int, bool]]]:
        if order == "given":
            return _best_directions(select, passes, s_pose, p_pose, cost)
        return _held_karp(select, passes, s_pose, p_pose, cost)

    rounds = 0
    while True:
        rounds += 1
        total, seq = solve()
        legs = _legs(seq, passes, s_pose, p_pose)
        unknown = [(a, b) for a, b, _ in legs if true_cost(a, b) is None]
        if not unknown:
            break
        for a, b in unknown:
            what = next(w for x, y, w in legs if x is a and y is b)
            say(f"planning the way {what}")
            connect(a, b)
    if not math.isfinite(total):
        blocked = [
            (what, a, b)
            for a, b, what in legs
            if true_cost(a, b) is not None and not math.isfinite(true_cost(a, b))
        ]
        msgs = []
        for what, a, b in blocked:
            direct = shortest(a, b, p.min_turn_radius_m).sample(0.25)
            names = free.blockers(direct) or [BOUNDARY]
            msgs.append(f"{what}: no feasible turn, the way is blocked by {' and '.join(names)}")
        raise RouteError("no feasible route: " + "; ".join(msgs))
    segments: list[Segment] = []
    pose = s_pose
    for k, (wid, rev) in enumerate(seq):
        ps = passes[(wid, rev)]
        conn = connect(pose, ps.entry)
        segments.append(Segment("approach" if k == 0 else "turn", conn, False))
        segments.append(Segment("lead_in", ps.lead_in, True, wid, rev))
        segments.append(Segment("windrow", ps.traverse, True, wid, rev))
        lead_out, run_out = ps.split_run_out()
        if ps.lead_out_m > 0:
            segments.append(Segment("lead_out", lead_out, True, wid, rev))
        else:
            run_out = ps.run_out
        segments.append(Segment("run_out", run_out, False, wid, rev))
        pose = ps.exit
    if p_pose is not None:
        segments.append(Segment("park", connect(pose, p_pose), False))
    route = Route(segments, list(seq), (float(origin[0]), float(origin[1])), p)
    route.info = {"rounds": rounds, "turns_planned": len(cache), "states": len(states)}
    return route


def _legs(seq, passes, s_pose, p_pose) -> list[tuple[tuple, tuple, str]]:
    legs = []
    pose, name = s_pose, "the start"
    for wid, rev in seq:
        ps = passes[(wid, rev)]
        legs.append((pose, ps.entry, f"from {name} to windrow {wid}"))
        pose, name = ps.exit, f"the end of windrow {wid}"
    if p_pose is not None:
        legs.append((pose, p_pose, f"from {name} to the parking position"))
    return legs


def _best_directions(select, passes, s_pose, p_pose, cost) -> tuple[float, list[tuple[int, bool]]]:
    """The given order; each windrow's direction by dynamic programming."""
    best: dict[bool, tuple[float, list]] = {}
    for rev in (False, True):
        if (select[0], rev) in passes:
            best[rev] = (cost(s_pose, passes[(select[0], rev)].entry), [(select[0], rev)])
    for wid in select[1:]:
        nxt: dict[bool, tuple[float, list]] = {}
        for rev in (False, True):
            if (wid, rev) not in passes:
                continue
            entry = passes[(wid, rev)].entry
            opts = [
                (c + cost(passes[seq[-1]].exit, entry), seq + [(wid, rev)])
                for c, seq in best.values()
            ]
            nxt[rev] = min(opts, key=lambda t: t[0])
        best = nxt
    finals = []
    for c, seq in best.values():
        finals.append(
            (c + (cost(passes[seq[-1]].exit, p_pose) if p_pose is not None else 0.0), seq)
        )
    return min(finals, key=lambda t: t[0])


def _held_karp(select, passes, s_pose, p_pose, cost) -> tuple[float, list[tuple[int, bool]]]:
    """Order and directions together: dynamic programming over subsets."""
    ids = list(select)
    n = len(ids)
    dp: dict[tuple[int, int, bool], tuple[float, tuple | None]] = {}
    for j, wid in enumerate(ids):
        for rev in (False, True):
            if (wid, rev) in passes:
                dp[(1 << j, j, rev)] = (cost(s_pose, passes[(wid, rev)].entry), None)
    for size in range(2, n + 1):
        for combo in itertools.combinations(range(n), size):
            mask = sum(1 << j for j in combo)
            for j in combo:
                for rev in (False, True):
                    if (ids[j], rev) not in passes:
                        continue
                    entry = passes[(ids[j], rev)].entry
                    prev_mask = mask & ~(1 << j)
                    best = None
                    for i in combo:
                        if i == j:
                            continue
                        for prev_rev in (False, True):
                            key = (prev_mask, i, prev_rev)
                            if key not in dp:
                                continue
                            c = dp[key][0] + cost(passes[(ids[i], prev_rev)].exit, entry)
                            if best is None or c < best[0]:
                                best = (c, key)
                    if best is not None:
                        dp[(mask, j, rev)] = best
    full = (1 << n) - 1
    ends = []
    for j in range(n):
        for rev in (False, True):
            if (full, j, rev) in dp:
                c = dp[(full, j, rev)][0]
                if p_pose is not None:
                    c += cost(passes[(ids[j], rev)].exit, p_pose)
                ends.append((c, (full, j, rev)))
    total, key = min(ends, key=lambda t: t[0])
    seq = []
    while key is not None:
        _, j, rev = key
        seq.append((ids[j], rev))
        key = dp[key][1]
    return total, seq[::-1]


def check_route(
    route: Route,
    windrows: Sequence[DetectedWindrow],
    boundary: Polygon,
    site_obstacles: Sequence[tuple[str, Polygon]] = (),
) -> dict:
    """Exact checks of a route: what each segment touches that it must not, the
    largest curvature, and whether each selected windrow is traversed tip to tip."""
    origin = np.asarray(route.origin_xy)
    local_boundary = translate(boundary, -origin[0], -origin[1])
    fp = route.params.footprint
    violations = []
    for k, seg in enumerate(route.segments):
        obst = _obstacles(windrows, site_obstacles, origin, except_id=seg.windrow_id)
        hits = collisions(seg.poses, fp, local_boundary, obst)
        if hits:
            violations.append(f"segment {k} ({seg.kind}) touches {' and '.join(hits)}")
    poses = route.poses()
    seg_len = np.hypot(*np.diff(poses[:, :2], axis=0).T)
    dyaw = np.abs((np.diff(poses[:, 2]) + math.pi) % (2 * math.pi) - math.pi)
    ok = seg_len > 1e-6
    # Curvature over 0.5 m windows (single 10 cm steps carry rounding).
    s = np.concatenate(([0.0], np.cumsum(seg_len)))
    yaw = np.unwrap(poses[:, 2])
    grid = np.arange(0.0, s[-1], 0.1)
    yg = np.interp(grid, s, yaw)
    w = 5
    kappa = np.abs(yg[w:] - yg[:-w]) / (grid[w:] - grid[:-w]) if len(grid) > w else np.zeros(1)
    del dyaw, ok
    gaps = float(
        max(
            (
                np.hypot(*(a.poses[-1, :2] - b.poses[0, :2]))
                for a, b in zip(route.segments, route.segments[1:], strict=False)
            ),
            default=0.0,
        )
    )
    full = {}
    by_id = {w.id: w for w in windrows}
    for seg in route.segments:
        if seg.kind == "windrow":
            tl = by_id[seg.windrow_id].turning_line - origin
            ends = tl[[-1, 0]] if seg.reverse else tl[[0, -1]]
            full[seg.windrow_id] = bool(
                np.hypot(*(seg.poses[0, :2] - ends[0])) < 0.05
                and np.hypot(*(seg.poses[-1, :2] - ends[1])) < 0.05
            )
    return {
        "violations": violations,
        "max_curvature_1pm": float(kappa.max()) if len(kappa) else 0.0,
        "min_turn_radius_m": route.params.min_turn_radius_m,
        "max_joint_gap_m": gaps,
        "traversed_in_full": full,
    }
