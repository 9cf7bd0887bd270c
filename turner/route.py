"""`turner route plan`: the route through the operator's windrows (nav/route/planner.py).

    turner route plan windrows.geojson --select 2,4 --start X,Y,YAW \\
        --boundary site.geojson --out route.geojson [--order optimal] [--park X,Y,YAW]

Coordinates are the map's (those of windrows.geojson), YAW in radians from
east, counter-clockwise. The machine's footprint comes from ``[machine]``,
the turning radius, lead-in, run-out and clearance from ``[route]``. The
obstacles are the site's structures and what detection found standing on the
yard. A bad file, an unknown windrow, or a start, boundary or parking position
that leaves no feasible route ends with a one-line message naming the
windrow or turn at fault, and exit code 2; nothing is written then.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path


def configure(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    p = sub.add_parser("plan", help="windrows + site -> route.geojson")
    p.add_argument("windrows", help="windrows.geojson (turner windrows detect)")
    p.add_argument("--select", required=True, metavar="IDS", help="windrow ids, e.g. 2,4")
    p.add_argument("--start", required=True, metavar="X,Y,YAW", help="where the turner stands")
    p.add_argument(
        "--boundary", required=True, metavar="GEOJSON", help="the site: boundary, structures"
    )
    p.add_argument("--out", required=True, help="route.geojson to write")
    p.add_argument("--order", choices=("given", "optimal"), default="given")
    p.add_argument(
        "--park", metavar="X,Y,YAW", help="where to end (default: the site's park point)"
    )
    p.add_argument("--no-park", action="store_true", help="end at the last windrow's run-out")
    p.add_argument("--config", metavar="FILE", help="turner TOML configuration")
    p.add_argument("--plot", metavar="PNG", help="the route over the windrows")


def _pose(text: str, name: str) -> tuple[float, float, float]:
    try:
        v = tuple(float(x) for x in text.split(","))
    except ValueError:
        v = ()
    if len(v) != 3 or not all(math.isfinite(x) for x in v):
        raise ValueError(f"{name}: expected X,Y,YAW (metres, metres, radians), got {text!r}")
    return v  # type: ignore[return-value]


def _ids(text: str) -> list[int]:
    try:
        ids = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise ValueError(f"--select: expected windrow ids such as 2,4, got {text!r}") from None
    if not ids:
        raise ValueError("--select: name at least one windrow")
    return ids


def run(args: argparse.Namespace) -> int:
    from nav.route.site import RouteError
    from nav.windrows.model import WindrowError
    from plc.config import ConfigError, load_config

    try:
        config = load_config(args.config)
        return _plan(args, config)
    except (ConfigError, RouteError, WindrowError, ValueError) as err:
        print(f"turner route: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("\ninterrupted; nothing written", file=sys.stderr)
        return 130


def route_params(config):  # -> nav.route.planner.RouteParams
    from nav.route.planner import RouteParams

    m, r = config.machine, config.route
    return RouteParams(
        min_turn_radius_m=r.min_turn_radius_m,
        lead_in_m=r.lead_in_m,
        run_out_m=r.run_out_m,
        lead_out_m=r.lead_out_m,
        clearance_m=r.clearance_m,
        length_m=m.length_m,
        outer_width_m=m.outer_width_m,
        clear_width_m=m.clear_width_m,
    )


def _plan(args: argparse.Namespace, config) -> int:
    import shapely

    from nav.route.geojson import write_route
    from nav.route.planner import check_route, plan_route
    from nav.route.site import RouteError, read_site
    from nav.windrows.geojson import read_windrows

    out = Path(args.out)
    if out.suffix.lower() not in (".geojson", ".json"):
        raise ValueError(f"--out: expected a .geojson file, got {out.name!r}")
    select = _ids(args.select)
    start = _pose(args.start, "--start")
    windrows, detected = read_windrows(args.windrows)
    site = read_site(args.boundary)
    park = _pose(args.park, "--park") if args.park else (None if args.no_park else site.park)
    obstacles = list(site.obstacles) + [
        (f"obstacle {k + 1} ({o.reason.split('(')[0].strip()})", shapely.Polygon(o.outline))
        for k, o in enumerate(detected)
    ]
    t0 = time.perf_counter()

    def say(msg: str) -> None:
        print(f"  [{time.perf_counter() - t0:6.1f} s] {msg}", file=sys.stderr, flush=True)

    route = plan_route(
        windrows,
        select,
        start,
        site.boundary,
        obstacles,
        park,
        args.order,
        route_params(config),
        say,
    )
    checks = check_route(route, windrows, site.boundary, obstacles)
    if checks["violations"]:  # the planner's raster is conservative: this would be a bug
        raise RouteError(
            "the planned route fails its exact check: " + "; ".join(checks["violations"])
        )
    write_route(out, route, checks)
    if args.plot:
        from nav.route.plot import plot_route

        plot_route(args.plot, route, windrows, site.boundary, obstacles)
    order = ", ".join(f"{wid}{' (reversed)' if rev else ''}" for wid, rev in route.order)
    print(
        f"route through windrows {order}: {route.length_m:.1f} m, {len(route.segments)} segments, "
        f"tightest turn radius {1 / max(checks['max_curvature_1pm'], 1e-9):.2f} m, "
        f"planned in {time.perf_counter() - t0:.1f} s -> {out}"
        + (f", {args.plot}" if args.plot else "")
    )
    return 0
