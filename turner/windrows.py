"""`turner windrows map|detect`: the LiDAR map of the plant, and the windrows in it.

``turner windrows map SCANS --poses POSES --out plant.ply``: the LiDAR's
recording of the drive and the fused poses (nav's follow log, a
``t_s,x_m,y_m[,z_m],yaw_rad[,pitch_rad,roll_rad]`` CSV, or a TUM trajectory)
become one georeferenced cloud, float64 (nav/windrows/mapping.py); the
LiDAR's mount comes from the configuration's ``[lidar]`` section. SCANS is
the sensor's packets as a PCAP (``.pcap`` or ``.pcap.gz``: decoded through
sensing/velodyne/, every return deskewed with the pose at its firing time;
the input's counters, packets, dropped and frames, are printed), or per-scan
clouds in the sensor frame from another driver (a folder of PCD/PLY named by
their time in seconds, or a CSV index ``file,t_s``).

``turner windrows detect CLOUD --out windrows.geojson [--plot map.png]``:
PLY, PCD, LAS or LAZ in; the windrows as GeoJSON out (nav/windrows/geojson.py);
the clear width from ``[machine]``, the turning line's bend limit from ``[route]``.

Bad input (an empty, truncated or corrupt cloud, NaN or absurd
coordinates, a cloud without a windrow, a bad configuration) ends with a
one-line message and exit code 2; nothing is written then, and what is
written goes through a temporary file and a rename.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path


def configure(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    m = sub.add_parser("map", help="scans + poses -> one georeferenced cloud")
    m.add_argument(
        "scans",
        help="the LiDAR's packets (.pcap, .pcap.gz), or a folder of per-scan PCD/PLY files "
        "(named by time, s) or a CSV index",
    )
    m.add_argument("--poses", required=True, help="nav follow log, pose CSV or TUM trajectory")
    m.add_argument(
        "--out", required=True, help="the cloud to write (.ply keeps float64; .las/.laz)"
    )
    m.add_argument("--config", metavar="FILE", help="turner TOML configuration ([lidar] mount)")
    m.add_argument("--voxel-m", type=float, default=0.0, help="thin the map to one point per voxel")
    m.add_argument("--min-range-m", type=float, default=1.0, help="drop returns nearer than this")
    m.add_argument("--max-range-m", type=float, default=80.0, help="drop returns farther than this")
    m.add_argument(
        "--origin-xy",
        metavar="E,N",
        help="add this to the poses' x, y (poses in a local frame, the map in UTM)",
    )
    d = sub.add_parser("detect", help="windrows in a cloud -> GeoJSON")
    d.add_argument("cloud", help="PLY, PCD, LAS or LAZ in map coordinates (metres)")
    d.add_argument("--out", required=True, help="windrows.geojson to write")
    d.add_argument("--plot", metavar="PNG", help="top view: height map, outlines, ridges, ids")
    d.add_argument("--config", metavar="FILE", help="turner TOML configuration")
    d.add_argument("--crop", metavar="XMIN,YMIN,XMAX,YMAX", help="only this box (map coordinates)")
    d.add_argument("--voxel-m", type=float, help="clustering voxel (default 0.2 m)")
    d.add_argument("--quiet", action="store_true", help="no progress lines")


def _fail(msg: str) -> int:
    print(f"turner windrows: {msg}", file=sys.stderr)
    return 2


def _numbers(text: str, n: int, name: str) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != n or not all(abs(v) < 1e12 for v in values):
        raise ValueError(f"{name}: expected {n} comma-separated numbers, got {text!r}")
    return values


def run(args: argparse.Namespace) -> int:
    from nav.windrows.model import WindrowError
    from plc.config import ConfigError, load_config
    from sensing.cloud_io import CloudError

    try:
        config = load_config(args.config)
    except ConfigError as err:
        return _fail(str(err))
    try:
        if args.action == "map":
            return _map(args, config)
        return _detect(args, config)
    except (CloudError, WindrowError, ValueError) as err:
        return _fail(str(err))
    except KeyboardInterrupt:
        print("\ninterrupted; nothing written", file=sys.stderr)
        return 130


def _detect(args: argparse.Namespace, config) -> int:
    from dataclasses import replace

    from nav.windrows.detect import DetectParams, detect
    from nav.windrows.geojson import write_windrows
    from sensing.cloud_io import read_cloud

    out = Path(args.out)
    if out.suffix.lower() not in (".geojson", ".json"):
        raise ValueError(f"--out: expected a .geojson file, got {out.name!r}")
    params = DetectParams(
        clear_width_m=config.machine.clear_width_m,
        curve_min_radius_m=config.route.turning_line_min_radius_m,
    )
    if args.crop:
        params = replace(params, crop=_numbers(args.crop, 4, "--crop"))
    if args.voxel_m is not None:
        if not 0.02 <= args.voxel_m <= 1.0:
            raise ValueError(f"--voxel-m: expected 0.02..1.0, got {args.voxel_m}")
        params = replace(params, voxel_m=args.voxel_m)
    t0 = time.perf_counter()

    def say(msg: str) -> None:
        if not args.quiet:
            print(f"  [{time.perf_counter() - t0:6.1f} s] {msg}", file=sys.stderr, flush=True)

    say(f"reading {args.cloud}")
    t_read, c_read = time.perf_counter(), time.process_time()
    xyz = read_cloud(args.cloud)
    read = {
        "read_s": round(time.perf_counter() - t_read, 3),
        "read_cpu_s": round(time.process_time() - c_read, 3),
    }
    say(f"{len(xyz):,} points")
    det = detect(xyz, params, progress=say, in_place=True, validated=True)
    info = {"source": str(args.cloud), "origin_xy": list(det.origin_xy), **read, **det.stats}
    write_windrows(out, det.windrows, det.obstacles, info)
    if args.plot:
        from nav.windrows.plot import plot_map

        say("plotting")
        xyz[:, 0] -= det.origin_xy[0]  # the top view is drawn in local metres
        xyz[:, 1] -= det.origin_xy[1]
        plot_map(
            args.plot,
            xyz,
            det.ground,
            det.origin_xy,
            det.windrows,
            det.obstacles,
            Path(args.cloud).name,
        )
    for w in det.windrows:
        print(
            f"windrow {w.id}: {w.length_m:.1f} m long, base {w.base_width_m:.2f} m, "
            f"height {w.height_m:.2f} m, {w.volume_m3:.0f} m3, turning line {w.turning_line_kind} "
            f"covers {w.coverage:.1%}, confidence {w.confidence:.2f}"
        )
    print(
        f"{len(det.windrows)} windrows, {len(det.obstacles)} other objects in "
        f"{time.perf_counter() - t0:.1f} s -> {out}" + (f", {args.plot}" if args.plot else "")
    )
    return 0


def _map(args: argparse.Namespace, config) -> int:
    from nav.windrows.mapping import build_map, read_poses, read_scan_index
    from sensing.cloud_io import write_cloud
    from sensing.lidar_mount import Mount

    out = Path(args.out)
    if args.voxel_m < 0 or args.voxel_m > 1.0:
        raise ValueError(f"--voxel-m: expected 0..1.0, got {args.voxel_m}")
    if not 0 <= args.min_range_m < args.max_range_m:
        raise ValueError("--min-range-m must be >= 0 and below --max-range-m")
    offset = _numbers(args.origin_xy, 2, "--origin-xy") if args.origin_xy else (0.0, 0.0)
    t0 = time.perf_counter()
    poses = read_poses(args.poses)
    mount = Mount.from_config(config.lidar)

    def say(msg: str) -> None:
        print(f"  [{time.perf_counter() - t0:6.1f} s] {msg}", file=sys.stderr, flush=True)

    limits = {
        "offset_xy": offset,
        "min_range_m": args.min_range_m,
        "max_range_m": args.max_range_m,
        "voxel_m": args.voxel_m,
        "progress": say,
    }
    if str(args.scans).lower().endswith((".pcap", ".pcap.gz")):
        from nav.windrows.mapping import build_map_from_frames
        from nav.windrows.scans import PacketInput, pcap_frames

        if not Path(args.scans).is_file():
            raise ValueError(f"{args.scans}: no such PCAP file")
        source = PacketInput()
        cloud, stats = build_map_from_frames(
            pcap_frames(args.scans, source), poses, mount, **limits
        )
        write_cloud(out, cloud)
        c = source.counters()
        print(
            f"lidar input: {c['packets']} packets, {c['dropped']} dropped, {c['frames']} frames "
            f"({c['model']}, {c['return_mode']}, {c['rpm']} rpm); {stats['frames_used']} frames "
            f"mapped, {stats['outside_poses']} outside the poses, {c['frames_untimed']} untimed"
        )
        print(f"{len(cloud):,} points in {time.perf_counter() - t0:.1f} s -> {out}")
        return 0
    cloud, stats = build_map(read_scan_index(args.scans), poses, mount, **limits)
    write_cloud(out, cloud)
    print(
        f"{stats['scans_used']} of {stats['scans']} scans, {len(cloud):,} points "
        f"in {time.perf_counter() - t0:.1f} s -> {out}"
    )
    return 0
