"""The plant's map: per-scan LiDAR clouds + fused poses -> one georeferenced cloud.

The paper drives the tilted LiDAR around the windrows and georeferences each
scan with the navigation pose. Each scan (sensor frame, metres) is
transformed by the mount (``Mount``: tilt, roll, yaw and lever arm in the
body frame x forward, y left, z up, origin on the ground between the tracks
under the drum, as in the configuration's ``[lidar]``) and by the machine's
pose at the scan's time, interpolated between the two nearest poses
(position linearly, attitude by spherical interpolation, scipy ``Slerp``):

    p_world = R_wb(t) (R_bs p_sensor + lever_arm) + t_wb(t)

Everything is float64 and relative to a round local origin (the first
pose, to the metre), added back at the end: a UTM-sized map keeps its
millimetres. A scan is taken as one instant (a spinning LiDAR turns in
0.1 s, 5 cm at 0.5 m/s: deskewing would need the pose per firing, which a
recorded scan file does not carry). Scans outside the poses' time span
are skipped and counted, as are non-finite returns (a no-return).

Poses: nav's follow log (``turner nav --follow --log``: ``unix_s``,
``x_m``, ``y_m``, ``yaw_rad``: a 2-D pose, so flat ground is assumed), a CSV
with a header ``t_s,x_m,y_m[,z_m],yaw_rad[,pitch_rad,roll_rad]`` (pitch +
nose down, roll + left up), or a TUM trajectory (``t x y z qx qy qz qw``).
Scans: a folder of ``<t_s>.pcd`` / ``<t_s>.ply`` files, or a CSV index
``file,t_s`` (paths relative to it).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from nav.windrows.model import WindrowError
from nav.windrows.scans import MapFrame
from sensing.cloud_io import SUFFIXES, read_cloud
from sensing.lidar_mount import Mount


class PoseError(WindrowError):
    """A pose or scan index that cannot be used (the message names file and line)."""


@dataclass(frozen=True)
class Trajectory:
    """Poses sorted by time: positions (N, 3) and attitudes (world <- body)."""

    t_s: np.ndarray
    xyz_m: np.ndarray
    attitude: Rotation
    planar: bool  # only x, y, yaw were known

    def __post_init__(self) -> None:
        object.__setattr__(self, "_slerp", Slerp(self.t_s, self.attitude))

    def at(self, t_s: float) -> tuple[np.ndarray, Rotation]:
        if not self.t_s[0] <= t_s <= self.t_s[-1]:
            raise ValueError(f"time {t_s} outside the poses' span")
        p = np.array([np.interp(t_s, self.t_s, self.xyz_m[:, k]) for k in range(3)])
        return p, self._slerp([t_s])[0]  # type: ignore[attr-defined]

    def covers(self, t0_s: float, t1_s: float) -> bool:
        return bool(self.t_s[0] <= t0_s and t1_s <= self.t_s[-1])


def interpolate_poses(
    t_s: np.ndarray, xyz_m: np.ndarray, attitude: Rotation, t_query: np.ndarray
) -> tuple[np.ndarray, Rotation]:
    """Poses at many times (inside ``t_s``'s span): positions linearly, attitudes along
    the shortest rotation between the two poses either side (as ``Slerp``)."""
    i = np.clip(np.searchsorted(t_s, t_query, side="right") - 1, 0, len(t_s) - 2)
    w = (t_query - t_s[i]) / (t_s[i + 1] - t_s[i])
    pos = xyz_m[i] + w[:, None] * (xyz_m[i + 1] - xyz_m[i])
    a0 = attitude[i]
    rel = (a0.inv() * attitude[i + 1]).as_rotvec()
    return pos, a0 * Rotation.from_rotvec(w[:, None] * rel)


DESKEW_STEP_S = 1e-3  # one pose per millisecond of a rotation: 1 mm of travel at 1 m/s


def deskew(
    points_sensor_m: np.ndarray,
    t_points_s: np.ndarray,
    t_s: np.ndarray,
    xyz_m: np.ndarray,
    attitude: Rotation,
    mount: Mount,
) -> np.ndarray:
    """Each return into the world with the pose at its own firing time (a rotation
    takes 0.1 s, 10 cm at 1 m/s): the times binned to ``DESKEW_STEP_S``, one pose
    interpolated per bin. ``t_s, xyz_m, attitude``: the poses (positions relative
    to a local origin)."""
    bins = np.round(t_points_s / DESKEW_STEP_S)
    ub, inv = np.unique(bins, return_inverse=True)
    pos, att = interpolate_poses(t_s, xyz_m, attitude, ub * DESKEW_STEP_S)
    body = mount.to_body(points_sensor_m)
    r_wb = att.as_matrix()[inv]  # (N, 3, 3)
    return np.einsum("nij,nj->ni", r_wb, body) + pos[inv]


def _trajectory(t: list[float], xyz: list, rot: Rotation, planar: bool, where: str) -> Trajectory:
    t_arr = np.asarray(t, dtype=float)
    if len(t_arr) < 2:
        raise PoseError(f"{where}: needs at least two poses, found {len(t_arr)}")
    order = np.argsort(t_arr, kind="stable")
    t_arr = t_arr[order]
    keep = np.concatenate(([True], np.diff(t_arr) > 0))  # repeated times: the first one
    xyz_arr = np.asarray(xyz, dtype=float)[order][keep]
    rot = rot[order][keep]
    t_arr = t_arr[keep]
    if not (np.isfinite(t_arr).all() and np.isfinite(xyz_arr).all()):
        raise PoseError(f"{where}: NaN or infinite values in the poses")
    return Trajectory(t_arr, xyz_arr, rot, planar)


def read_poses(path: str | Path) -> Trajectory:
    """A trajectory from a follow log, a pose CSV or a TUM file (see the module doc)."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as err:
        raise PoseError(f"cannot read poses {path}: {err.strerror}") from None
    except UnicodeDecodeError:
        raise PoseError(f"{path}: not a text file of poses") from None
    lines = [ln for ln in text.splitlines() if ln.strip()]
    if not lines:
        raise PoseError(f"{path}: no poses in the file")
    first = lines[0].lstrip()
    if first.startswith("#") or _is_number_row(first.split()):
        return _read_tum(path, lines)
    rows = list(csv.DictReader(lines))
    cols = set(rows[0].keys()) if rows else set()
    if {"unix_s", "x_m", "y_m", "yaw_rad", "phase"} <= cols:
        time_key = "unix_s"  # nav's follow log
    elif {"t_s", "x_m", "y_m", "yaw_rad"} <= cols:
        time_key = "t_s"
    else:
        raise PoseError(
            f"{path}: unknown pose format: a CSV needs t_s,x_m,y_m,yaw_rate columns "
            "(or nav's follow log), or a TUM file t x y z qx qy qz qw"
        )
    t, xyz, eul = [], [], []
    planar = "z_m" not in cols
    for i, r in enumerate(rows, start=2):
        try:
            vals = [float(r[time_key]), float(r["x_m"]), float(r["y_m"]), float(r["yaw_rad"])]
            z = float(r["z_m"]) if not planar else 0.0
            pitch = float(r.get("pitch_rad") or 0.0)
            roll = float(r.get("roll_rad") or 0.0)
        except (TypeError, ValueError):
            if time_key == "unix_s":
                continue  # the follow log has rows before the first fix
            raise PoseError(f"{path}: line {i}: not a number") from None
        if not all(math.isfinite(v) for v in (*vals, z, pitch, roll)):
            if time_key == "unix_s":
                continue
            raise PoseError(f"{path}: line {i}: NaN or infinite value")
        t.append(vals[0])
        xyz.append((vals[1], vals[2], z))
        eul.append((vals[3], pitch, roll))
    if len(t) < 2:
        raise PoseError(f"{path}: needs at least two poses, found {len(t)}")
    return _trajectory(t, xyz, Rotation.from_euler("ZYX", eul), planar, str(path))


def _is_number_row(parts: list[str]) -> bool:
    try:
        [float(p) for p in parts]
    except ValueError:
        return False
    return len(parts) == 8


def _read_tum(path: Path, lines: list[str]) -> Trajectory:
    t, xyz, quat = [], [], []
    for i, ln in enumerate(lines, start=1):
        if ln.lstrip().startswith("#"):
            continue
        parts = ln.split()
        if len(parts) != 8:
            raise PoseError(f"{path}: line {i}: a TUM pose has 8 numbers (t x y z qx qy qz qw)")
        try:
            v = [float(p) for p in parts]
        except ValueError:
            raise PoseError(f"{path}: line {i}: not a number") from None
        if not all(math.isfinite(x) for x in v):
            raise PoseError(f"{path}: line {i}: NaN or infinite value")
        q = np.asarray(v[4:])
        if not 0.5 < np.linalg.norm(q) < 1.5:
            raise PoseError(f"{path}: line {i}: the quaternion is not a rotation")
        t.append(v[0])
        xyz.append(v[1:4])
        quat.append(q / np.linalg.norm(q))
    if len(t) < 2:
        raise PoseError(f"{path}: needs at least two poses, found {len(t)}")
    return _trajectory(t, xyz, Rotation.from_quat(quat), False, str(path))


def read_scan_index(path: str | Path) -> list[tuple[float, Path]]:
    """(time, file) of every scan, sorted by time."""
    path = Path(path)
    out: list[tuple[float, Path]] = []
    if path.is_dir():
        for f in sorted(path.iterdir()):
            if f.suffix.lower() not in SUFFIXES:
                continue
            try:
                out.append((float(f.stem), f))
            except ValueError:
                raise PoseError(
                    f"{f}: a scan in a folder is named by its time in seconds (e.g. 12.300.pcd)"
                ) from None
    elif path.is_file():
        try:
            rows = list(csv.DictReader(path.read_text().splitlines()))
        except (OSError, UnicodeDecodeError) as err:
            raise PoseError(f"cannot read scan index {path}: {err}") from None
        for i, r in enumerate(rows, start=2):
            try:
                out.append((float(r["t_s"]), (path.parent / r["file"]).resolve()))
            except (KeyError, TypeError, ValueError):
                raise PoseError(f"{path}: line {i}: a scan index has columns file,t_s") from None
    else:
        raise PoseError(f"{path}: no such folder or scan index")
    if not out:
        raise PoseError(f"{path}: no scans (PCD, PLY, LAS, LAZ) found")
    return sorted(out, key=lambda r: r[0])


def voxel_thin(xyz: np.ndarray, voxel_m: float) -> np.ndarray:
    """One point per occupied voxel (the centroid), relative coordinates kept float64."""
    base = xyz.min(axis=0)
    q = np.floor((xyz - base) / voxel_m).astype(np.int64)
    key = (q[:, 0] << 42) | (q[:, 1] << 21) | q[:, 2]
    _, inverse, counts = np.unique(key, return_inverse=True, return_counts=True)
    return np.column_stack([np.bincount(inverse, weights=xyz[:, k]) / counts for k in range(3)])


def build_map_from_frames(
    frames: Iterable[MapFrame],
    poses: Trajectory,
    mount: Mount,
    offset_xy: tuple[float, float] = (0.0, 0.0),
    min_range_m: float = 1.0,
    max_range_m: float = 80.0,
    voxel_m: float = 0.0,
    progress: Callable[[str], None] | None = None,
) -> tuple[np.ndarray, dict]:
    """The map from decoded LiDAR frames (nav/windrows/scans.py), every return
    deskewed with the pose at its firing time: (N, 3) float64 map coordinates and
    counts; PoseError if no frame lies within the poses."""
    say = progress or (lambda _m: None)
    origin = np.round(poses.xyz_m[0]).copy()
    origin[2] = 0.0
    local = poses.xyz_m - origin
    parts: list[np.ndarray] = []
    stats = {"frames_used": 0, "outside_poses": 0, "out_of_range": 0}
    for k, frame in enumerate(frames):
        t0, t1 = frame.span_s
        if not poses.covers(t0, t1):
            stats["outside_poses"] += 1
            continue
        p = frame.points_sensor_m
        r2 = np.einsum("ij,ij->i", p, p)
        keep = (r2 >= min_range_m**2) & (r2 <= max_range_m**2)
        stats["out_of_range"] += int((~keep).sum())
        parts.append(deskew(p[keep], frame.t_s[keep], poses.t_s, local, poses.attitude, mount))
        stats["frames_used"] += 1
        if k % 50 == 0:
            say(f"frame {k + 1}")
    return _assembled(parts, "LiDAR frame", poses, origin, offset_xy, voxel_m, stats)


def build_map(
    scans: list[tuple[float, Path]],
    poses: Trajectory,
    mount: Mount,
    offset_xy: tuple[float, float] = (0.0, 0.0),
    min_range_m: float = 1.0,
    max_range_m: float = 80.0,
    voxel_m: float = 0.0,
    progress: Callable[[str], None] | None = None,
) -> tuple[np.ndarray, dict]:
    """(N, 3) float64 map coordinates and counts; PoseError if no scan fits the poses."""
    say = progress or (lambda _m: None)
    origin = np.round(poses.xyz_m[0]).copy()
    origin[2] = 0.0
    parts: list[np.ndarray] = []
    stats = {
        "scans": len(scans),
        "scans_used": 0,
        "outside_poses": 0,
        "no_return": 0,
        "out_of_range": 0,
    }
    next_report = 0
    for k, (t, file) in enumerate(scans):
        if not poses.t_s[0] <= t <= poses.t_s[-1]:
            stats["outside_poses"] += 1
            continue
        p = read_cloud(file, allow_nonfinite=True)
        finite = np.isfinite(p).all(axis=1)
        stats["no_return"] += int((~finite).sum())
        p = p[finite]
        r = np.linalg.norm(p, axis=1)
        keep = (r >= min_range_m) & (r <= max_range_m)
        stats["out_of_range"] += int((~keep).sum())
        body = mount.to_body(p[keep])
        pos, att = poses.at(t)
        parts.append(att.apply(body) + (pos - origin))
        stats["scans_used"] += 1
        if k >= next_report:
            say(f"scan {k + 1}/{len(scans)}")
            next_report = k + max(1, len(scans) // 10)
    return _assembled(parts, "scan", poses, origin, offset_xy, voxel_m, stats)


def _assembled(
    parts: list[np.ndarray],
    what: str,
    poses: Trajectory,
    origin: np.ndarray,
    offset_xy: tuple[float, float],
    voxel_m: float,
    stats: dict,
) -> tuple[np.ndarray, dict]:
    """The placed parts as one map cloud in map coordinates (thinned), its size in stats."""
    if not parts:
        raise PoseError(
            f"no {what} lies within the poses' time span "
            f"({poses.t_s[0]:.3f} .. {poses.t_s[-1]:.3f} s)"
        )
    cloud = np.vstack(parts)
    if voxel_m > 0:
        cloud = voxel_thin(cloud, voxel_m)
    cloud[:, 0] += origin[0] + offset_xy[0]
    cloud[:, 1] += origin[1] + offset_xy[1]
    stats["points"] = int(len(cloud))
    return cloud, stats
