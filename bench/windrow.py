"""`turner bench windrow --windrows 2,4 [--out DIR]`: the paper's scenario 3, end to end.

The machine's real job on a generated plant (sim/plants.py), each step a
real command as an operator would run it:

1. **Survey**: the tilted VLP-32C driven round the windrows (sim/survey.py):
   its packets recorded (``survey/lidar.pcap``, through the lidar package's
   encoder and PCAP writer) and sent as UDP datagrams to the live mapper
   (nav/windrows/live.py ``LiveMapper``: decoded as they arrive, each frame
   mapped into the live voxel map once the fused poses cover it), the fused
   poses recorded (``survey/poses.tum``); `turner windrows map` then maps the
   PCAP as a recorded drive would (``batch_map.json``: its input counters).
2. The windrows detected from the live map as the drive ends (timed from
   the survey's end: ``live_map.json``, summary ``live_map``) ->
   ``windrows.geojson``, ``plant.ply`` and ``map.png`` (or ``--map CLOUD``:
   a map made before, through ``turner windrows detect``, the batch path);
   ``turner route plan`` -> ``route.geojson`` and ``route_plan.png``.
3. **The drive**: the whole stack as processes (bench/stack.py: sensor
   simulator -> EKF -> tracker -> OPC-UA -> PLC -> CAN -> MCU simulator and
   plant), navigation following the route (``turner nav --follow``) with the
   drum requested on the lead-ins and windrows only; the plant slips and the
   drum loads the tracks (sim/plant.py). Disabled cleanly at the end.
4. **The figures and summary.json**: the standard ones (bench/analysis/report.py:
   2D error to the route, limit violations, clean disable) plus
   ``windrows_turned``, ``coverage``, ``lateral_error_max_m``,
   ``lateral_error_rms_m`` (bench/analysis/windrow_metrics.py) and the plots
   ``route.png``, ``drum.png``, ``lateral.png`` (bench/analysis/windrow_plots.py).

The plant: ``--layout demo --seed 1`` (four 35-40 m windrows) by default;
``--layout short`` is the bench test's two 12 m windrows.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

PLANT_SLIP = {"--left-slip": "0.02", "--right-slip": "0.03", "--yaw-slip": "0.03"}
DRUM_LOAD = {"--drum-load-left": "0.04", "--drum-load-right": "0.06"}
MIN_COVERAGE = 0.95
MAX_LATERAL_ERROR_M = 0.05
LIVE_VOXEL_M = 0.1  # the live map's voxel
LIVE_WINDROWS_S = 5.0  # the windrows within this of the survey's end


@dataclass
class WindrowSettings:
    """Scenario 3's settings (`turner bench windrow`; turner/bench.py has the options)."""

    windrows: str | None = None  # the windrows to turn, e.g. "2,4"
    layout: str = "demo"  # plant layout: demo, rows, blocks, short
    seed: int = 1
    order: str = "given"  # route order: given | optimal
    map: str | None = None  # a map cloud instead of surveying
    no_park: bool = False  # end after the last windrow
    survey_spacing_m: float = 1.0  # one scan per this much travel
    config: str | None = None  # turner TOML configuration
    guard: str | None = None  # the protective field guard: None off, "none" no objects, a script
    out: str | None = None  # run folder
    can_interface: str | None = None  # an existing bus instead of a loopback hub
    can_channel: str = "vcan0"


def _step(name: str, args: list[str], log: Path) -> None:
    """One `turner` command as its own process; its one-line error ends the scenario."""
    with open(log, "w") as fh:
        proc = subprocess.run(
            [sys.executable, "-m", "turner", *args],
            stdout=fh,
            stderr=subprocess.STDOUT,
            timeout=1800,
        )
    text = log.read_text().strip().splitlines()
    if proc.returncode != 0:
        last = next(
            (ln for ln in reversed(text) if ln.startswith("turner ")), text[-1] if text else ""
        )
        raise ScenarioStepError(f"{name} failed (exit {proc.returncode}): {last}", proc.returncode)
    for line in text:
        if not line.lstrip().startswith("["):
            print(f"    {line}", flush=True)


class ScenarioStepError(RuntimeError):
    def __init__(self, msg: str, code: int) -> None:
        super().__init__(msg)
        self.code = code


def run_windrow(args: WindrowSettings) -> int:
    from sim.plants import generate
    from siteconf.config import ConfigError, load_site_config

    t_start = time.monotonic()
    try:
        selected = [int(x) for x in (args.windrows or "").split(",") if x.strip()]
    except ValueError:
        print(
            f"turner bench: --windrows: expected ids such as 2,4, got {args.windrows!r}",
            file=sys.stderr,
        )
        return 2
    if not selected:
        print(
            "turner bench: windrow: name the windrows to turn, e.g. --windrows 2,4", file=sys.stderr
        )
        return 2
    if not 0.2 <= args.survey_spacing_m <= 5.0:
        print("turner bench: --survey-spacing-m: expected 0.2..5 m", file=sys.stderr)
        return 2
    try:
        config = load_site_config(args.config)
        plant = generate(args.seed, args.layout)
    except (ConfigError, ValueError) as err:
        print(f"turner bench: {err}", file=sys.stderr)
        return 2
    out = Path(args.out or Path("runs") / time.strftime(f"windrow-{args.layout}-%Y%m%d-%H%M%S"))
    out.mkdir(parents=True, exist_ok=True)
    cfg_args = ["--config", args.config] if args.config else []

    def stage(msg: str) -> None:
        print(f"[{time.monotonic() - t_start:6.1f} s] {msg}", flush=True)

    print(
        f"bench windrow: scenario 3 on plant {plant.name}, turning windrows {args.windrows}",
        flush=True,
    )
    files = plant.write(out / "plant")
    try:
        if args.map:
            cloud = Path(args.map)
            stage(f"using the map {cloud}")
        else:
            cloud = out / "plant.ply"
            stage("survey: the LiDAR driven round the windrows, mapped live")
            survey, counters, live = _survey(
                plant, out / "survey", config, args.survey_spacing_m, stage
            )
            live_info = _detect_live(out, plant, config, live, counters, survey, stage)
            stage(
                f"survey: {survey['scans']} rotations, {survey['points']:,} returns, "
                f"{survey['packets']} packets ({survey['pcap_bytes'] / 1e6:.0f} MB PCAP); the "
                f"windrows {live_info['seconds_survey_end_to_windrows']:.1f} s after the "
                "drive's end"
            )
            stage("the batch map from the survey's PCAP (turner windrows map)")
            batch = _batch_map(out, survey, cfg_args)
            (out / "batch_map.json").write_text(json.dumps(batch, indent=1) + "\n")
        if args.map:
            stage("detecting the windrows")
            _step(
                "turner windrows detect",
                [
                    "windrows",
                    "detect",
                    str(cloud),
                    "--out",
                    str(out / "windrows.geojson"),
                    "--plot",
                    str(out / "map.png"),
                    *cfg_args,
                ],
                out / "detect.log",
            )
        sx, sy, syaw = plant.start_pose
        ox, oy = plant.origin_xy
        stage("planning the route")
        _step(
            "turner route plan",
            [
                "route", "plan", str(out / "windrows.geojson"),
                "--select", ",".join(map(str, selected)),
                "--start", f"{sx + ox!r},{sy + oy!r},{syaw!r}", "--boundary", str(files["site"]),
                "--out", str(out / "route.geojson"), "--plot", str(out / "route_plan.png"),
                "--order", args.order, *cfg_args, *(["--no-park"] if args.no_park else []),
            ],
            out / "route.log",
        )  # fmt: skip
    except ScenarioStepError as err:
        print(f"turner bench: {err}", file=sys.stderr)
        return err.code if err.code == 2 else 1
    plan = _write_plan(out, plant, config)
    can_bus = (
        (args.can_interface, args.can_channel) if getattr(args, "can_interface", None) else None
    )
    try:
        summary = _drive_and_report(out, plant, config, plan, selected, stage, can_bus, args.guard)
    except KeyboardInterrupt:
        print(f"\ninterrupted; every process stopped; partial run in {out}", file=sys.stderr)
        return 130
    from bench.analysis.report import format_summary

    print(format_summary(summary))
    print(
        f"  windrows turned {summary['windrows_turned']} of {summary['windrows_selected']}, "
        f"coverage {summary['coverage']:.1%}, lateral error to the turning line max "
        f"{_mm(summary['lateral_error_max_m'])} rms {_mm(summary['lateral_error_rms_m'])}"
    )
    for name, key in (("live mapper", "live_map"), ("batch mapper", "batch_map")):
        c = summary.get(key, {})
        c = c.get("input", c)
        if "packets" in c:
            print(
                f"  {name} input: {c['packets']} packets, {c['dropped']} dropped, "
                f"{c['frames']} frames, {c.get('frames_mapped', 0)} mapped"
            )
    print(f"run folder: {out.resolve()}  ({time.monotonic() - t_start:.0f} s)")
    print(f"  map: {cloud.resolve()}  (top view {(out / 'map.png').resolve()})")
    print(f"  windrows: {(out / 'windrows.geojson').resolve()}")
    print(f"  route: {(out / 'route.geojson').resolve()}")
    for name in sorted(summary.get("plots", {}).values()):
        print(f"  plot: {(out / name).resolve()}")
    return 0 if summary.get("passed") else 1


def _mm(v: float | None) -> str:
    return "n/a" if v is None else f"{v * 1000:.1f} mm"


def _survey(plant, folder: Path, config, spacing_m: float, stage):
    """The survey drive, the LiDAR's packets into a PCAP and over UDP to the live
    mapper, which maps each frame as it arrives: (counts, the LiveMapper's counters,
    the LiveMap)."""
    from nav.windrows.live import LiveMap, LiveMapper
    from sensing.lidar_mount import Mount
    from sim.lidar import Lidar, Vlp32cParams
    from sim.survey import SurveyParams, run_survey

    mount = Mount.from_config(config.lidar)
    lidar = Lidar(params=Vlp32cParams(), mount=mount, seed=plant.seed)
    live = LiveMap(mount, plant.origin_xy, voxel_m=LIVE_VOXEL_M)
    mapper = LiveMapper(live, mount)
    ports = mapper.listen("127.0.0.1")
    params = SurveyParams(spacing_m=spacing_m, seed=plant.seed, start_unix_s=round(time.time()))
    udp_to = ("127.0.0.1", ports["data"], ports["position"])
    try:
        info = run_survey(plant, folder, lidar, params, stage, live=mapper, udp_to=udp_to)
    finally:
        counters = mapper.finish()
    stage(
        f"live mapper input: {counters['packets']} packets, {counters['dropped']} dropped, "
        f"{counters['frames']} frames ({counters['frames_mapped']} mapped)"
    )
    return info, counters, live


def _batch_map(out: Path, survey: dict, cfg_args: list[str]) -> dict[str, Any]:
    """`turner windrows map` on the survey's PCAP and poses (the batch path a
    recorded drive takes): its input counters, for the summary."""
    import re

    log = out / "map.log"
    _step(
        "turner windrows map",
        [
            "windrows", "map", survey["pcap"], "--poses", survey["poses"],
            "--out", str(out / "survey" / "batch_map.ply"), "--voxel-m", str(LIVE_VOXEL_M),
            *cfg_args,
        ],
        log,
    )  # fmt: skip
    m = re.search(
        r"lidar input: (\d+) packets, (\d+) dropped, (\d+) frames .*; (\d+) frames mapped",
        log.read_text(),
    )
    if m is None:
        raise ScenarioStepError("turner windrows map printed no input counters", 1)
    keys = ("packets", "dropped", "frames", "frames_mapped")
    return {k: int(v) for k, v in zip(keys, m.groups(), strict=True)}


def _detect_live(out: Path, plant, config, live, counters, survey, stage) -> dict[str, Any]:
    """Windrows from the live map the moment the drive ends (in this process,
    as the mapping process would), timed from the survey's end; then the map
    (plant.ply) and its top view (map.png) for the record."""
    from nav.windrows.detect import DetectParams, detect
    from nav.windrows.geojson import write_windrows
    from sensing.cloud_io import write_cloud

    t_end = time.perf_counter()
    cloud = live.cloud()
    params = DetectParams(
        clear_width_m=config.machine.clear_width_m,
        curve_min_radius_m=config.route.turning_line_min_radius_m,
    )
    det = detect(cloud, params, validated=True)
    seconds = time.perf_counter() - t_end
    info = {
        "source": "live map",
        "origin_xy": list(det.origin_xy),
        "seconds_survey_end_to_windrows": round(seconds, 2),
        "live_map": {
            "frames": live.stats.frames,
            "returns": live.stats.returns,
            "voxels": len(cloud),
            "voxel_m": live.voxel_m,
            "mapper_cpu_s": round(live.stats.seconds, 3),
            "returns_per_s_cpu": round(live.stats.returns / max(live.stats.seconds, 1e-9)),
            "input": counters,
            "survey": {
                k: survey[k] for k in ("scans", "points", "packets", "pcap_bytes", "udp_sent")
            },
        },
        **det.stats,
    }
    write_windrows(out / "windrows.geojson", det.windrows, det.obstacles, info)
    (out / "live_map.json").write_text(json.dumps(info, indent=1) + "\n")
    stage(f"{len(det.windrows)} windrows from the live map in {seconds:.1f} s")
    write_cloud(out / "plant.ply", cloud)
    from nav.windrows.plot import plot_map

    local = cloud - np.array([det.origin_xy[0], det.origin_xy[1], 0.0])
    plot_map(
        out / "map.png", local, det.ground, det.origin_xy, det.windrows, det.obstacles, "live map"
    )
    return info


def _write_plan(out: Path, plant, config) -> Path:
    import tomli_w

    plan = {
        "name": f"windrow-{plant.name}",
        "controller": "tracker",
        "path": {
            "kind": "route",
            "file": "route.geojson",
            "offset_xy_m": list(plant.origin_xy),
            "speed_mps": config.route.speed_mps,
        },
    }
    path = out / "follow.toml"
    path.write_text(tomli_w.dumps(plan))
    return path


def _drive_and_report(
    out: Path, plant, config, plan: Path, selected, stage, can_bus, guard: str | None = None
) -> dict[str, Any]:
    from bench.observe import BENCH_PROFILE, PAUSE_TOLERANT_MCU_ARGS
    from bench.stack import Stack, _merge
    from nav.follow_plan import load_plan

    follow = load_plan(plan)
    overrides = _merge(BENCH_PROFILE, {})
    mcu_args = list(PAUSE_TOLERANT_MCU_ARGS)
    for flag, value in {**PLANT_SLIP, **DRUM_LOAD}.items():
        mcu_args += [flag, value]
    timeout_s = follow.path.length_m / 0.25 + 120.0
    stage(f"driving the route ({follow.path.length_m:.0f} m) through the whole stack")
    disable_s = t0_unix = None
    done = ""
    with Stack(
        out,
        config=overrides,
        start_pose=plant.start_pose,
        mcu_args=mcu_args,
        gnss=True,
        can_bus=can_bus,
        guard=guard,
        guard_plant=f"{plant.layout}:{plant.seed}",
    ) as st:
        nav = st.start_nav(follow=plan, arm=True)
        m = nav.wait_for_line(r"SCRIPT START unix_s=(\S+)", 90.0)
        t0_unix = float(m.group(1))
        stage("following (the drum on the lead-ins and windrows only)")
        deadline = time.monotonic() + timeout_s
        next_print = 0.0
        while time.monotonic() < deadline:
            lines = nav.lines
            done = next((ln for ln in lines if ln.startswith("FOLLOW ")), "")
            if done or not nav.running:
                break
            if guard is not None and guard != "none":
                from bench.analysis.guard_checks import stopped_for_object

                if stopped_for_object(st):
                    done = "GUARD protective stop: the machine stands before the object"
                    break
            if time.monotonic() >= next_print:
                prog = next((ln for ln in reversed(lines) if ln.startswith("t=")), "")
                if prog:
                    print(f"  {prog}", flush=True)
                next_print = time.monotonic() + 5.0
            time.sleep(0.2)
        stage(done or "the route was not finished in time")
        disable_s = time.time() - t0_unix
        try:
            st.operator("disable")
        except Exception as err:  # noqa: BLE001 - a stack that went wrong cannot always be disabled
            print(f"  disable at the end: {err}", flush=True)
        time.sleep(2.0)
    stage("measuring and plotting")
    return _report(out, plant, config, follow, selected, st, t0_unix, disable_s, done)


def _report(
    out: Path, plant, config, follow, selected, st, t0_unix, disable_s, done
) -> dict[str, Any]:
    import shapely

    from bench import commands
    from bench.analysis import metrics, plots
    from bench.analysis.follow import analyse_log, follow_commands, read_log
    from bench.analysis.report import check_expectations, write_summary
    from bench.analysis.windrow_metrics import end_errors, summarise
    from bench.analysis.windrow_plots import plot_drum, plot_lateral, plot_route_run
    from bench.paths import TargetPath
    from bench.scenario import Expect
    from nav.route.site import read_site
    from nav.windrows.geojson import read_windrows

    path = follow.path
    target = TargetPath("route", path.points, path.s, path.headings, path.curvatures)
    log_path = out / "nav-follow.csv"
    rows, follower = None, {"error": "no nav-follow.csv"}
    if log_path.exists():
        log = read_log(log_path)
        rows = [commands.CommandRow(*r) for r in follow_commands(log)] or None
        truth_raw = metrics.read_truth(st.truth_log)
        arrays = None
        if truth_raw.unix_s is not None and len(truth_raw):
            offset = float(np.median(truth_raw.unix_s - truth_raw.t_s))
            arrays = (truth_raw.t_s + offset, truth_raw.x_m, truth_raw.y_m, truth_raw.yaw_rad)
        follower = analyse_log(log, arrays)
    data = metrics.load_run(
        st.truth_log,
        st.bus_log,
        path=target,
        script=rows,
        config=config,
        scenario="windrow",
        t0_unix_s=t0_unix,
        disable_s=disable_s,
    )
    windrows, detected = read_windrows(out / "windrows.geojson")
    tr = data.truth
    xy = np.column_stack([tr.x_m, tr.y_m])
    wsum, passes = summarise(
        plant,
        list(selected),
        windrows,
        tr.t_s,
        xy,
        tr.drum_rps,
        config.machine.clear_width_m,
        config.limits.drum_speed_rps,
    )
    files = plots.plot_run(out, data)
    site = read_site(out / "plant" / "site.geojson")
    obstacles = list(site.obstacles) + [(o.reason, shapely.Polygon(o.outline)) for o in detected]
    route = _route_for_plot(windrows, out)
    heightmap = _heightmap(out, plant, route.origin_xy)
    files["route"] = plot_route_run(
        out / "route.png",
        route,
        windrows,
        site.boundary,
        obstacles,
        xy + np.asarray(plant.origin_xy),
        heightmap,
    )
    nav_drum = None
    if rows:
        nav_drum = (np.array([r.t_s for r in rows]), np.array([float(r.drum) for r in rows]))
    files["drum"] = plot_drum(out / "drum.png", data, passes, nav_drum)
    files["lateral"] = plot_lateral(out / "lateral.png", passes)
    checks = check_expectations(Expect(final_mcu_mode="STOCK", safety_reactions=0), data.metrics)

    def row(name: str, expected: Any, actual: Any, ok: bool) -> None:
        checks.append({"check": name, "expected": expected, "actual": actual, "passed": bool(ok)})

    row(
        "follower_reached_end", True, done.startswith("FOLLOW DONE"), done.startswith("FOLLOW DONE")
    )
    row(
        "windrows_turned",
        list(selected),
        wsum["windrows_turned"],
        sorted(wsum["windrows_turned"]) == sorted(selected),
    )
    row("coverage", f">= {MIN_COVERAGE:g}", wsum["coverage"], wsum["coverage"] >= MIN_COVERAGE)
    lat = wsum["lateral_error_max_m"]
    row(
        "lateral_error_max_m",
        f"<= {MAX_LATERAL_ERROR_M:g}",
        lat,
        lat is not None and lat <= MAX_LATERAL_ERROR_M,
    )
    detection = json.loads((out / "windrows.geojson").read_text()).get("detection", {})
    live_in = detection.get("live_map", {}).get("input")
    if live_in is not None:  # the survey's packets reached the live map, every return
        row("live_map_packets_dropped", 0, live_in["dropped"], live_in["dropped"] == 0)
        cast = detection["live_map"]["survey"]["points"]
        row("live_map_returns", cast, live_in["returns"], live_in["returns"] == cast)
    route_info = json.loads((out / "route.geojson").read_text()).get("route", {})
    extra = {
        **wsum,
        "description": "scenario 3: map, detect, plan, turn the selected windrows closed loop",
        "driver": "follower",
        "plant": {
            "name": plant.name,
            "layout": plant.layout,
            "seed": plant.seed,
            "origin_xy": list(plant.origin_xy),
        },
        "plant_model": {
            k.lstrip("-").replace("-", "_"): float(v)
            for k, v in {**PLANT_SLIP, **DRUM_LOAD}.items()
        },
        "detection": {
            "windrows": len(windrows),
            "points": detection.get("points"),
            "seconds": round(
                sum(
                    v
                    for k, v in detection.items()
                    if k.endswith("_s")
                    and "_cpu" not in k
                    and isinstance(v, float)
                    and not k.startswith("seconds_")
                ),
                2,
            ),
        },
        "end_errors": end_errors(plant, windrows),
        "route": {
            "order": route_info.get("order"),
            "length_m": route_info.get("length_m"),
            "max_curvature_1pm": route_info.get("checks", {}).get("max_curvature_1pm"),
            "violations": route_info.get("checks", {}).get("violations"),
        },
        "follower": follower,
        "plots": {name: Path(p).name for name, p in files.items()},
    }
    if "seconds_survey_end_to_windrows" in detection:
        after = detection["seconds_survey_end_to_windrows"]
        extra["live_map"] = {
            **detection.get("live_map", {}),
            "seconds_survey_end_to_windrows": after,
            "within_s": LIVE_WINDROWS_S,
            "within": bool(after <= LIVE_WINDROWS_S),
        }
    if (out / "batch_map.json").exists():
        extra["batch_map"] = json.loads((out / "batch_map.json").read_text())
    if st.guard is not None:
        from bench.analysis.guard_checks import guard_checks

        extra["guard"] = guard_checks(st, checks, row)
    summary_path = write_summary(out, data.metrics, checks, extra)
    return json.loads(summary_path.read_text())


def _route_for_plot(windrows, out: Path):
    """The route.geojson's segments as a Route (map coordinates -> its local origin)."""
    from nav.route.planner import Route, RouteParams, Segment

    data = json.loads((out / "route.geojson").read_text())
    origin = np.round(np.asarray(windrows[0].ridge[0, :2]))
    segs = []
    for f in data["features"]:
        xy = np.asarray(f["geometry"]["coordinates"], dtype=float) - origin
        d = np.gradient(xy, axis=0)
        poses = np.column_stack([xy, np.arctan2(d[:, 1], d[:, 0])])
        pr = f["properties"]
        segs.append(
            Segment(
                pr["kind"], poses, bool(pr["drum"]), pr.get("windrow_id"), bool(pr.get("reverse"))
            )
        )
    order = [(o["windrow_id"], o["reverse"]) for o in data["route"]["order"]]
    return Route(segs, order, (float(origin[0]), float(origin[1])), RouteParams())


def _heightmap(out: Path, plant, origin_xy):
    """Height above ground of the LiDAR map on a 0.25 m grid (for the route figure)."""
    try:
        from nav.windrows.ground import fit_ground
        from nav.windrows.plot import height_raster
        from sensing.cloud_io import read_cloud

        cloud = read_cloud(out / "plant.ply") if (out / "plant.ply").exists() else None
    except Exception:  # noqa: BLE001 - the figure can do without it
        return None
    if cloud is None:
        return None
    cloud[:, 0] -= origin_xy[0]
    cloud[:, 1] -= origin_xy[1]
    ground = fit_ground(cloud)
    return height_raster(cloud, ground)
