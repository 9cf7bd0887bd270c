"""The plant's top view for the HMI's map: the LiDAR map as a small grey PNG.

Each cell (``cell_m``) takes the highest return above the lowest one near it,
so windrows show light on a dark yard; written once at start (tens of kB).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def write_top_view(
    cloud_file: str | Path, out: str | Path, cell_m: float = 0.4
) -> tuple[float, float, float, float]:
    """Write the PNG; returns its bounds (min x, min y, max x, max y) in map coordinates."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    from sensing.cloud_io import read_cloud

    xyz = np.asarray(read_cloud(Path(cloud_file)), dtype=float)[:, :3]
    x0, y0 = np.floor(xyz[:, :2].min(axis=0))
    x1, y1 = np.ceil(xyz[:, :2].max(axis=0))
    nx, ny = int((x1 - x0) / cell_m) + 1, int((y1 - y0) / cell_m) + 1
    ix = ((xyz[:, 0] - x0) / cell_m).astype(int)
    iy = ((xyz[:, 1] - y0) / cell_m).astype(int)
    top = np.full((ny, nx), -np.inf)
    low = np.full((ny, nx), np.inf)
    np.maximum.at(top, (iy, ix), xyz[:, 2])
    np.minimum.at(low, (iy, ix), xyz[:, 2])
    ground = np.nanpercentile(np.where(np.isfinite(low), low, np.nan), 5)
    height = np.where(np.isfinite(top), top - ground, 0.0)
    img = np.clip(height / 2.5, 0.0, 1.0)[::-1]  # north up
    plt.imsave(out, img, cmap="gray", vmin=0.0, vmax=1.0)
    return (float(x0), float(y0), float(x0 + nx * cell_m), float(y0 + ny * cell_m))
