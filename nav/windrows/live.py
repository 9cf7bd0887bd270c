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
            world = p.astype(np.float64) @ rot.T + shift
            q = np.floor(world / self.voxel_m).astype(np.int64) + _HALF
            key = (q[:, 0] << (2 * _BITS)) | (q[:, 1] << _BITS) | q[:, 2]
            uk, inv = np.unique(key, return_inverse=True)
            sums = np.empty((len(uk), 4))
            for k in range(3):
                sums[:, k] = np.bincount(inv, weights=world[:, k], minlength=len(uk))
            sums[:, 3] = np.bincount(inv, minlength=len(uk))
            self._add(uk, sums)
            self.stats.used += len(p)
        self.stats.seconds += time.process_time() - t0
        return int(len(p))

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
