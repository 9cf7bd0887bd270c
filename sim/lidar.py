"""A spinning LiDAR on the bench: rays cast into a scene of triangle meshes (open3d).

Two parts, kept apart so the protective field can reuse them:

* **The scene** (``Scene``): the static plant as triangle meshes in one
  open3d ``RaycastingScene`` (BVH built once): the ground as a height field
  (0.25 m), each windrow as a fine mesh along its own centreline (5 cm across,
  so the crest is where the profile puts it), the heaps, the walls (their
  base and top following the ground) and the level boxes. Moving objects (a
  walking person, a wheel loader) are ``MovingObject``s given per scan: they
  go into a small scene of their own, cast in the same call, and the nearer
  hit wins, so the big static BVH is never rebuilt.
* **The sensor** (``Lidar``): beams x columns rays (``LidarParams``, default
  an OS1-32-like 32 x 1024, +-22.5 deg, 10 Hz), or the VLP-32C's own pattern
  (``Vlp32cParams``: its 32 lasers at -25..+15 deg with their azimuth offsets,
  a firing sequence every 55.296 us, about 1808 sequences a turn at 600 rpm,
  sensing/velodyne/: exactly the rays velodyne-decoder puts its returns on),
  the mount (tilt, roll, yaw and the lever
  arm, sensing.lidar_mount.Mount: the configuration's ``[lidar]``), range
  limits, range noise (Gaussian, along the ray) and random dropouts.
  ``scan(scene, position, attitude, objects)`` returns the returns in the
  *sensor frame*, as the real sensor's driver would, plus ring, azimuth and
  what each return hit. A scan is one instant (no motion skew).
  ``cast_rays`` casts any rays given in the sensor frame (the bench's VLP-32C
  casts each tick's firings so, sim/guard_scene.py).

The vehicle's attitude on the yard (z, pitch, roll from the ground under it)
comes from ``pose_on_ground``, a rigid-body stand-in for the terrain model.
One 32 x 1024 frame costs about 10 ms of ray casting on this VM after the
first (which builds the BVH, ~1-2 s for a plant).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from sensing.lidar_mount import Mount
from sim.plants import Box, CompostPlant, Heap, WindrowTruth

GROUND_CELL_M = 0.25
KIND_NAMES = ("ground", "windrow", "heap", "wall", "loading_station", "wheel_loader", "object")


@dataclass(frozen=True)
class LidarParams:
    beams: int = 32
    fov_up_deg: float = 22.5
    fov_down_deg: float = -22.5
    columns: int = 1024
    rate_hz: float = 10.0
    min_range_m: float = 0.5
    max_range_m: float = 100.0
    range_noise_m: float = 0.015
    dropout: float = 0.002  # share of returns lost at random

    def __post_init__(self) -> None:
        if self.beams < 1 or self.columns < 1:
            raise ValueError("beams and columns must be >= 1")
        if not self.fov_down_deg < self.fov_up_deg:
            raise ValueError("fov_down_deg must be below fov_up_deg")
        if not 0 <= self.min_range_m < self.max_range_m:
            raise ValueError("min_range_m must be >= 0 and below max_range_m")
        if self.range_noise_m < 0 or not 0 <= self.dropout < 1:
            raise ValueError("range_noise_m must be >= 0 and dropout in [0, 1)")

    def directions(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Unit rays in the sensor frame (x forward, y left, z up), ring and azimuth per ray."""
        el = np.radians(np.linspace(self.fov_down_deg, self.fov_up_deg, self.beams))
        az = np.linspace(0.0, 2 * math.pi, self.columns, endpoint=False)
        ring = np.tile(np.arange(self.beams), self.columns)
        azim = np.repeat(az, self.beams)
        elev = el[ring]
        d = np.column_stack(
            [np.cos(elev) * np.cos(azim), np.cos(elev) * np.sin(azim), np.sin(elev)]
        )
        return d, ring, azim


@dataclass(frozen=True)
class Vlp32cParams:
    """The VLP-32C (sensing/velodyne/vlp32c.py): one turn of firings from the
    cut behind the sensor, each laser's azimuth as the packets carry it."""

    rpm: float = 600.0
    return_mode: str = "strongest"
    min_range_m: float = 0.5
    max_range_m: float = 200.0
    range_noise_m: float = 0.015
    dropout: float = 0.002

    def __post_init__(self) -> None:
        if not 0 <= self.min_range_m < self.max_range_m:
            raise ValueError("min_range_m must be >= 0 and below max_range_m")
        if self.range_noise_m < 0 or not 0 <= self.dropout < 1:
            raise ValueError("range_noise_m must be >= 0 and dropout in [0, 1)")

    def stream(self, phase_unix: float = 0.0):
        from sensing.velodyne.decoder import CUT_AZIMUTH_DEG
        from sensing.velodyne.stream import FiringStream

        return FiringStream(self.rpm, self.return_mode, phase_unix, CUT_AZIMUTH_DEG)

    def directions(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        d, _ = self.rays()
        return d[0], d[1], d[2]

    def rays(self) -> tuple[tuple[np.ndarray, np.ndarray, np.ndarray], np.ndarray]:
        """((unit rays, ring, azimuth) per ray, the rays' origins) of one turn."""
        from sensing.velodyne.vlp32c import AZIMUTH_UNIT_DEG, beams

        f = self.stream().turn()
        d, o = f.rays_sensor()
        ring = np.broadcast_to(beams().ring, f.laser_cdeg.shape).reshape(-1)
        az = -np.radians(f.laser_cdeg.reshape(-1) * AZIMUTH_UNIT_DEG)  # CCW, as the grid's
        return (d.reshape(-1, 3), ring, np.mod(az, 2 * math.pi)), o.reshape(-1, 3)


# -- meshes -----------------------------------------------------------------------------


@dataclass(frozen=True)
class Mesh:
    vertices: np.ndarray  # (V, 3) float
    triangles: np.ndarray  # (T, 3) int

    def moved(self, x_m: float, y_m: float, z_m: float, yaw_rad: float) -> Mesh:
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)
        v = self.vertices
        out = np.column_stack(
            [c * v[:, 0] - s * v[:, 1] + x_m, s * v[:, 0] + c * v[:, 1] + y_m, v[:, 2] + z_m]
        )
        return Mesh(out, self.triangles)


def grid_mesh(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> Mesh:
    """Triangles over a (rows, cols) grid of vertices."""
    rows, cols = z.shape
    idx = np.arange(rows * cols).reshape(rows, cols)
    a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
    c, d = idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    tri = np.concatenate([np.column_stack([a, b, d]), np.column_stack([a, d, c])])
    return Mesh(np.column_stack([x.ravel(), y.ravel(), z.ravel()]), tri)


def box_mesh(length_m: float, width_m: float, height_m: float) -> Mesh:
    """A closed box, base centred on the origin, z from 0 to height."""
    hl, hw = 0.5 * length_m, 0.5 * width_m
    v = np.array(
        [[x, y, z] for z in (0.0, height_m) for y in (-hw, hw) for x in (-hl, hl)], dtype=float
    )
    tri = np.array(
        [
            [0, 2, 1], [1, 2, 3], [4, 5, 6], [5, 7, 6],  # bottom, top
            [0, 1, 4], [1, 5, 4], [2, 6, 3], [3, 6, 7],  # sides
            [0, 4, 2], [2, 4, 6], [1, 3, 5], [3, 7, 5],
        ]
    )  # fmt: skip
    return Mesh(v, tri)


def _ground_mesh(plant: CompostPlant) -> Mesh:
    minx, miny, maxx, maxy = plant.boundary().buffer(3.0).bounds
    xs = np.arange(minx, maxx + GROUND_CELL_M, GROUND_CELL_M)
    ys = np.arange(miny, maxy + GROUND_CELL_M, GROUND_CELL_M)
    gx, gy = np.meshgrid(xs, ys)
    return grid_mesh(gx, gy, plant.height_m(gx, gy))


def _windrow_mesh(plant: CompostPlant, w: WindrowTruth) -> Mesh:
    half = w.half_base_m
    r0, r1 = w.end_reach_m
    s = np.arange(-r0, w.crest_length_m + r1 + 0.05, 0.1)
    n = np.linspace(-half, half, int(round(2 * half / 0.05)) + 1)
    ss, nn = np.meshgrid(s, n)
    xy = w.point_sn(ss, nn)  # the centreline extended over the ends
    x, y = xy[..., 0], xy[..., 1]
    return grid_mesh(x, y, plant.height_m(x, y) + w.height_sn(ss, nn))


def _heap_mesh(plant: CompostPlant, hp: Heap) -> Mesh:
    r = hp.radius_m + 0.1
    xs = np.arange(-r, r + 0.1, 0.1) + hp.centre_m[0]
    ys = np.arange(-r, r + 0.1, 0.1) + hp.centre_m[1]
    gx, gy = np.meshgrid(xs, ys)
    return grid_mesh(gx, gy, plant.height_m(gx, gy) + hp.height_above_ground_m(gx, gy))


def _box_world_mesh(plant: CompostPlant, b: Box) -> Mesh:
    if b.follows_ground:  # a wall: base and top follow the ground, 1 m stations
        n = max(2, int(math.ceil(b.length_m)) + 1)
        u = np.linspace(-0.5 * b.length_m, 0.5 * b.length_m, n)
        c, s = math.cos(b.yaw_rad), math.sin(b.yaw_rad)
        verts = []
        for v_off in (-0.5 * b.width_m, 0.5 * b.width_m):
            x = b.centre_m[0] + c * u - s * v_off
            y = b.centre_m[1] + s * u + c * v_off
            g = plant.height_m(x, y)
            verts.append(np.column_stack([x, y, g - 0.2]))
            verts.append(np.column_stack([x, y, g + b.height_m]))
        v = np.vstack(verts)  # blocks: side A bottom, side A top, side B bottom, side B top
        ab, at, bb, bt = (np.arange(n) + k * n for k in range(4))

        def strip(p: np.ndarray, q: np.ndarray) -> np.ndarray:
            return np.concatenate(
                [np.column_stack([p[:-1], p[1:], q[1:]]), np.column_stack([p[:-1], q[1:], q[:-1]])]
            )

        tris = [strip(ab, at), strip(bb, bt), strip(at, bt)]
        for e in (0, n - 1):  # end faces
            tris.append(np.array([[ab[e], bb[e], bt[e]], [ab[e], bt[e], at[e]]]))
        return Mesh(v, np.vstack(tris))
    low = b.base_z_m - 0.5  # a level box, sunk a little into a sloping yard
    m = box_mesh(b.length_m, b.width_m, b.base_z_m + b.lift_m + b.height_m - low)
    return m.moved(b.centre_m[0], b.centre_m[1], low, b.yaw_rad)


@dataclass
class MovingObject:
    """A mesh in its own frame (base at z = 0) and where it is now."""

    mesh: Mesh
    x_m: float
    y_m: float
    z_m: float
    yaw_rad: float
    name: str = "object"

    def world(self) -> Mesh:
        return self.mesh.moved(self.x_m, self.y_m, self.z_m, self.yaw_rad)


class Scene:
    """The static plant in one raycasting scene (local metres), plus per-call movers."""

    def __init__(self, plant: CompostPlant) -> None:
        import open3d as o3d

        self._o3d = o3d
        self.plant = plant
        self._scene = o3d.t.geometry.RaycastingScene()
        self._kinds: dict[int, int] = {}
        meshes: list[tuple[str, Mesh]] = [("ground", _ground_mesh(plant))]
        meshes += [("windrow", _windrow_mesh(plant, w)) for w in plant.windrows]
        meshes += [("heap", _heap_mesh(plant, h)) for h in plant.heaps]
        meshes += [(b.kind, _box_world_mesh(plant, b)) for b in plant.boxes]
        self.triangles = 0
        for kind, mesh in meshes:
            gid = self._scene.add_triangles(
                o3d.core.Tensor(mesh.vertices.astype(np.float32)),
                o3d.core.Tensor(mesh.triangles.astype(np.uint32)),
            )
            self._kinds[int(gid)] = KIND_NAMES.index(kind)
            self.triangles += len(mesh.triangles)
        # open3d builds the BVH at the first cast: build it now, not in a frame.
        self._scene.cast_rays(o3d.core.Tensor(np.array([[0, 0, 100, 0, 0, -1]], np.float32)))

    def cast(
        self, origins: np.ndarray, directions: np.ndarray, objects: Sequence[MovingObject] = ()
    ) -> tuple[np.ndarray, np.ndarray]:
        """(distance, kind index) per ray; inf where nothing is hit."""
        o3d = self._o3d
        rays = o3d.core.Tensor(np.hstack([origins, directions]).astype(np.float32))
        res = self._scene.cast_rays(rays)
        t = res["t_hit"].numpy().astype(np.float64)
        gid = res["geometry_ids"].numpy()
        kind = np.full(len(t), -1, dtype=np.int64)
        hit = np.isfinite(t)
        lut = np.full(max(self._kinds) + 2, -1, dtype=np.int64)
        for g, k in self._kinds.items():
            lut[g] = k
        kind[hit] = lut[np.clip(gid[hit], 0, len(lut) - 1)]
        if objects:
            movers = o3d.t.geometry.RaycastingScene()
            for ob in objects:
                m = ob.world()
                movers.add_triangles(
                    o3d.core.Tensor(m.vertices.astype(np.float32)),
                    o3d.core.Tensor(m.triangles.astype(np.uint32)),
                )
            t2 = movers.cast_rays(rays)["t_hit"].numpy().astype(np.float64)
            nearer = t2 < t
            t[nearer] = t2[nearer]
            kind[nearer] = KIND_NAMES.index("object")
        return t, kind


@dataclass
class Scan:
    points_m: np.ndarray  # (N, 3) sensor frame
    ring: np.ndarray
    azimuth_rad: np.ndarray
    kind: np.ndarray  # what each return hit (KIND_NAMES index)


@dataclass
class Lidar:
    params: LidarParams | Vlp32cParams = field(default_factory=LidarParams)
    mount: Mount = field(
        default_factory=lambda: Mount(math.radians(15.0), 0.0, 0.0, (2.2, 0.0, 3.0))
    )
    seed: int = 0

    def __post_init__(self) -> None:
        if isinstance(self.params, Vlp32cParams):
            (self._dirs, self._ring, self._az), self._origins = self.params.rays()
        else:
            self._dirs, self._ring, self._az = self.params.directions()
            self._origins = np.zeros_like(self._dirs)
        self._rng = np.random.default_rng(self.seed)

    def sensor_pose(
        self, position_m: np.ndarray, attitude: Rotation
    ) -> tuple[np.ndarray, Rotation]:
        """The sensor's origin and attitude in the world for a body pose."""
        origin = attitude.apply(np.asarray(self.mount.lever_arm_m)) + np.asarray(position_m)
        return origin, attitude * self.mount.rotation

    def cast_rays(
        self,
        scene: Scene,
        position_m: np.ndarray,
        attitude: Rotation,
        dirs_sensor: np.ndarray,
        origins_sensor: np.ndarray | None = None,
        objects: Sequence[MovingObject] = (),
    ) -> tuple[np.ndarray, np.ndarray]:
        """(range along each ray from its origin, NaN for no return; kind) for
        rays in the sensor frame: range limits, noise and dropouts applied."""
        p = self.params
        origin, rot = self.sensor_pose(position_m, attitude)
        dirs_w = rot.apply(dirs_sensor)
        starts = np.broadcast_to(origin, dirs_w.shape)
        if origins_sensor is not None:
            starts = starts + rot.apply(origins_sensor)
        t, kind = scene.cast(starts, dirs_w, objects)
        keep = np.isfinite(t) & (t >= p.min_range_m) & (t <= p.max_range_m)
        if p.dropout > 0:
            keep &= self._rng.random(len(t)) >= p.dropout
        r = np.full(len(t), np.nan)
        r[keep] = t[keep] + self._rng.normal(0.0, p.range_noise_m, int(keep.sum()))
        return r, kind

    def scan(
        self,
        scene: Scene,
        position_m: np.ndarray,
        attitude: Rotation,
        objects: Sequence[MovingObject] = (),
    ) -> Scan:
        """One frame from the body pose (local metres, world <- body attitude)."""
        r, kind = self.cast_rays(scene, position_m, attitude, self._dirs, self._origins, objects)
        keep = np.isfinite(r)
        pts = self._origins[keep] + self._dirs[keep] * r[keep, None]
        return Scan(pts, self._ring[keep], self._az[keep], kind[keep])


def pose_on_ground(
    plant: CompostPlant,
    x_m: float,
    y_m: float,
    yaw_rad: float,
    length_m: float = 5.0,
    gauge_m: float = 3.3,
) -> tuple[np.ndarray, Rotation]:
    """Position (x, y, ground z) and attitude of a rigid machine standing on the yard:
    pitch from the ground at its front and rear, roll from under its tracks."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    hl, hg = 0.5 * length_m, 0.5 * gauge_m
    z = float(plant.height_m(np.array([x_m]), np.array([y_m]))[0])
    zf, zr = plant.height_m(
        np.array([x_m + c * hl, x_m - c * hl]), np.array([y_m + s * hl, y_m - s * hl])
    )
    zl, zrt = plant.height_m(
        np.array([x_m - s * hg, x_m + s * hg]), np.array([y_m + c * hg, y_m - c * hg])
    )
    pitch = math.atan2(zr - zf, 2 * hl)  # rear higher than the front: nose down, +
    roll = math.atan2(zl - zrt, 2 * hg)  # left higher than the right: left up, +
    return np.array([x_m, y_m, z]), Rotation.from_euler("ZYX", [yaw_rad, pitch, roll])
