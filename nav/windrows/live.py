"""The plant's map built while the survey drives: one voxel map, updated frame by frame.

``turner windrows map`` georeferences recorded scans in a batch after the
drive (nav/windrows/mapping.py). Here each LiDAR frame is added as it
arrives (a VLP-32C in single-return mode sends about 576 000 returns a
second, a frame every 0.1 s): its returns are transformed by the mount and
the frame's pose into the local frame (float64, metres about a round
origin), and each return is added to its voxel's sums (x, y, z and a count).
The map is the voxels' centroids, so detection can run on it seconds after
the drive ends, on a cloud whose size is set by the plant's area, not by
how long the drive was.

The voxels live in two sorted arrays (the key: the voxel's integer
coordinates packed in an int64; the sums beside it). A frame's returns are
reduced to their voxels (one ``np.unique`` of the frame), the voxels the map
has are updated in place (``np.searchsorted``), the new ones wait in a
buffer that is merged into the sorted arrays once it is a tenth of the map
(one linear merge), so a frame costs a few milliseconds whatever the map's
size. Everything is vectorised numpy on one core.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from nav.windrows.mapping import deskew
from nav.windrows.scans import MapFrame, PacketInput
from sensing.lidar_mount import Mount

_BITS = 21  # per axis in the key: 2^21 voxels of 5 cm = 105 km
_HALF = 1 << (_BITS - 1)
_MASK = (1 << _BITS) - 1


@dataclass
class LiveStats:
    frames: int = 0
    returns: int = 0  # every return offered
    used: int = 0  # in range and finite, added to the map
    merges: int = 0
    seconds: float = 0.0  # spent in add_frame (process time)
    extra: dict = field(default_factory=dict)


class LiveMap:
    """A voxel map in the local frame (``origin_xy`` plus metres), fed frame by frame."""

    def __init__(
        self,
        mount: Mount,
        origin_xy: tuple[float, float],
        voxel_m: float = 0.1,
        min_range_m: float = 1.0,
        max_range_m: float = 80.0,
    ) -> None:
        if not 0.02 <= voxel_m <= 1.0:
            raise ValueError(f"voxel_m: expected 0.02..1.0, got {voxel_m}")
        if not 0 <= min_range_m < max_range_m:
            raise ValueError("min_range_m must be >= 0 and below max_range_m")
        self.origin_xy = (float(origin_xy[0]), float(origin_xy[1]))
        self.voxel_m = float(voxel_m)
        self._r_bs = mount.rotation.as_matrix()
        self._lever = np.asarray(mount.lever_arm_m, dtype=float)
        self._min_r2, self._max_r2 = min_range_m**2, max_range_m**2
        self._keys = np.zeros(0, dtype=np.int64)
        self._sums = np.zeros((0, 4), dtype=np.float64)  # x, y, z, count
        self._new_keys: list[np.ndarray] = []
        self._new_sums: list[np.ndarray] = []
        self._pending = 0
        self.stats = LiveStats()

    def add_frame(
        self, points_sensor: np.ndarray, position_m: np.ndarray, rotation_wb: np.ndarray
    ) -> int:
        """Add one frame: returns (N, 3) in the sensor frame (NaN: no return), the
        body's position in the local frame (metres from ``origin_xy``) and its
        attitude as a 3x3 world <- body matrix. Returns how many were used."""
        import time

        t0 = time.process_time()
        p = np.asarray(points_sensor)
        self.stats.frames += 1
        self.stats.returns += len(p)
        r2 = np.einsum("ij,ij->i", p, p, dtype=np.float64)
        keep = (r2 >= self._min_r2) & (r2 <= self._max_r2)  # NaN fails both
        p = p[keep]
        if len(p):
            rot = np.asarray(rotation_wb, dtype=float) @ self._r_bs
            shift = np.asarray(rotation_wb, dtype=float) @ self._lever + np.asarray(position_m)
            self._add_world(p.astype(np.float64) @ rot.T + shift)
        self.stats.seconds += time.process_time() - t0
        return int(len(p))

    def in_range(self, points_sensor: np.ndarray) -> np.ndarray:
        """Which returns the map takes (range limits; NaN fails them)."""
        p = np.asarray(points_sensor)
        r2 = np.einsum("ij,ij->i", p, p, dtype=np.float64)
        return (r2 >= self._min_r2) & (r2 <= self._max_r2)

    def add_local(self, world_local_m: np.ndarray, offered: int) -> int:
        """Add returns already in the local frame (deskewed by the caller, LiveMapper),
        ``offered`` of them before the range limits."""
        import time

        t0 = time.process_time()
        self.stats.frames += 1
        self.stats.returns += int(offered)
        if len(world_local_m):
            self._add_world(np.asarray(world_local_m, dtype=np.float64))
        self.stats.seconds += time.process_time() - t0
        return int(len(world_local_m))

    def _add_world(self, world: np.ndarray) -> None:
        q = np.floor(world / self.voxel_m).astype(np.int64) + _HALF
        key = (q[:, 0] << (2 * _BITS)) | (q[:, 1] << _BITS) | q[:, 2]
        uk, inv = np.unique(key, return_inverse=True)
        sums = np.empty((len(uk), 4))
        for k in range(3):
            sums[:, k] = np.bincount(inv, weights=world[:, k], minlength=len(uk))
        sums[:, 3] = np.bincount(inv, minlength=len(uk))
        self._add(uk, sums)
        self.stats.used += len(world)

    def _add(self, keys: np.ndarray, sums: np.ndarray) -> None:
        if len(self._keys):
            at = np.searchsorted(self._keys, keys)
            at_c = np.minimum(at, len(self._keys) - 1)
            have = self._keys[at_c] == keys
            self._sums[at_c[have]] += sums[have]  # keys are unique within a frame
            keys, sums = keys[~have], sums[~have]
        if len(keys):
            self._new_keys.append(keys)
            self._new_sums.append(sums)
            self._pending += len(keys)
        if self._pending > max(200_000, len(self._keys) // 10):
            self._merge()

    def _merge(self) -> None:
        """The buffered new voxels into the sorted arrays (frames may repeat a key)."""
        if not self._pending:
            return
        keys = np.concatenate([self._keys, *self._new_keys])
        sums = np.concatenate([self._sums, *self._new_sums])
        uk, inv = np.unique(keys, return_inverse=True)
        out = np.zeros((len(uk), 4))
        for k in range(4):
            out[:, k] = np.bincount(inv, weights=sums[:, k], minlength=len(uk))
        self._keys, self._sums = uk, out
        self._new_keys, self._new_sums, self._pending = [], [], 0
        self.stats.merges += 1

    @property
    def voxels(self) -> int:
        self._merge()
        return int(len(self._keys))

    def cloud(self, min_returns: int = 1) -> np.ndarray:
        """The voxels' centroids (M, 3), float64 map coordinates (origin added back)."""
        self._merge()
        ok = self._sums[:, 3] >= min_returns
        c = self._sums[ok, :3] / self._sums[ok, 3:4]
        c[:, 0] += self.origin_xy[0]
        c[:, 1] += self.origin_xy[1]
        return c


class LiveMapper:
    """The live map fed as a real drive feeds it: the LiDAR's frames decoded from
    its packets (a UDP socket, or any iterable of frames) and the fused poses as
    navigation publishes them. A frame waits until the poses cover its last
    return, then every return goes in with the pose at its firing time
    (mapping.deskew); a frame older than the first pose is counted and left
    out. Thread-safe: the receiver thread adds frames, the pose source poses."""

    def __init__(self, live: LiveMap, mount: Mount, max_wait_frames: int = 50) -> None:
        import threading

        self.live = live
        self.mount = mount
        self.input = PacketInput()
        self.frames_mapped = 0
        self.outside_poses = 0
        self._lock = threading.Lock()
        self._t: list[np.ndarray] = []
        self._xyz: list[np.ndarray] = []
        self._att: list[Rotation] = []
        self._pending: list[MapFrame] = []
        self._max_wait = max_wait_frames
        self._thread = None
        self._stop = threading.Event()

    def add_poses(self, t_s: np.ndarray, xyz_m: np.ndarray, attitude: Rotation) -> None:
        """Fused poses in map coordinates (Unix s), in time order."""
        local = np.asarray(xyz_m, dtype=float) - (*self.live.origin_xy, 0.0)
        with self._lock:
            self._t.append(np.asarray(t_s, dtype=float))
            self._xyz.append(local)
            self._att.append(attitude)
            self._drain()

    def add_frame(self, frame: MapFrame) -> None:
        with self._lock:
            self._pending.append(frame)
            self._drain()

    def _poses(self) -> tuple[np.ndarray, np.ndarray, Rotation]:
        if len(self._t) > 1:
            self._t = [np.concatenate(self._t)]
            self._xyz = [np.concatenate(self._xyz)]
            self._att = [Rotation.concatenate(self._att)]
        return self._t[0], self._xyz[0], self._att[0]

    def _drain(self, final: bool = False) -> None:
        while self._pending:
            frame = self._pending[0]
            t0, t1 = frame.span_s
            if not self._t:
                if final or len(self._pending) > self._max_wait:
                    self._pending.pop(0)
                    self.outside_poses += 1
                    continue
                return
            t, xyz, att = self._poses()
            if t0 < t[0] or (t1 > t[-1] and (final or len(self._pending) > self._max_wait)):
                self._pending.pop(0)
                self.outside_poses += 1
                continue
            if t1 > t[-1]:
                return  # the poses are not there yet
            self._pending.pop(0)
            lo = max(0, int(np.searchsorted(t, t0, side="right")) - 2)
            hi = min(len(t), int(np.searchsorted(t, t1, side="left")) + 2)
            keep = self.live.in_range(frame.points_sensor_m)
            world = deskew(
                frame.points_sensor_m[keep], frame.t_s[keep], t[lo:hi], xyz[lo:hi], att[lo:hi],
                self.mount,
            )  # fmt: skip
            self.live.add_local(world, len(frame.points_sensor_m))
            self.frames_mapped += 1

    def listen(self, host: str = "127.0.0.1", data_port: int = 0, position_port: int = 0) -> dict:
        """Receive the LiDAR's datagrams (data and position ports; 0: any free one) in
        a thread; returns the ports bound ({"data": ..., "position": ...})."""
        import threading

        from nav.windrows.scans import udp_frames
        from sensing.velodyne.io import UdpPackets

        udp = UdpPackets(host, data_port, position_port)

        def run() -> None:
            try:
                for frame in udp_frames(udp, self.input, self._stop):
                    self.add_frame(frame)
            finally:
                udp.close()

        self._thread = threading.Thread(target=run, name="live-mapper", daemon=True)
        self._thread.start()
        return dict(udp.ports)

    def finish(self, settle_s: float = 0.5) -> dict:
        """Stop listening (after ``settle_s`` for the last datagrams), map what the poses
        cover; the input's counters and the mapper's."""
        import time

        if self._thread is not None:
            time.sleep(settle_s)
            self._stop.set()
            self._thread.join(5.0)
        with self._lock:
            self._drain(final=True)
        return {
            **self.input.counters(),
            "frames_mapped": self.frames_mapped,
            "frames_outside_poses": self.outside_poses,
        }
