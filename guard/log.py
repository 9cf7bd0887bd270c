"""The guard's log (``--log FILE``): one CSV row per judged LiDAR frame.

When it was judged and captured, the frame's counter, the verdict, the nearest
object, the protective and warning lengths, the field's curvature, the cells
with objects and remembered ones, the returns and the detector's time; then
the LiDAR input's state: data packets received and dropped so far, and the
sensor clock's estimate (offset of the receive time from the sensor's, drift,
trusted); then what the blind-zone memory worked with: the frame's confirmed
object cells anywhere it looked (the look-ahead beyond the warning field too),
the nearest of them (body x), the cells the memory carries, and the measured
motion that moved it. Line buffered, so a killed guard leaves its rows (bench/analysis reads them).
"""

from __future__ import annotations

from typing import TextIO

HEADER = (
    "t_unix,capture_unix,frame,verdict,object_distance_m,protective_m,warning_m,"
    "curvature_1pm,object_cells,remembered_cells,returns,detect_ms,"
    "packets,dropped,clock_offset_s,clock_drift_ppm,clock_trusted,"
    "seen_cells,nearest_seen_x_m,memory_cells,measured_mps,measured_radps\n"
)


def open_log(path: str) -> TextIO:
    """The log file, line-buffered, with its header."""
    log = open(path, "w", buffering=1)  # noqa: SIM115 - closed by the cycle
    log.write(HEADER)
    return log


def write_row(
    log: TextIO,
    t_unix: float,
    capture_unix: float,
    counter: int,
    fv,
    dt: float,
    lidar: dict | None = None,
    memory_cells: int = 0,
    measured: tuple[float, float] = (float("nan"), float("nan")),
) -> None:
    """One judged frame's row (``fv``: its FieldVerdict, ``dt``: the detector's
    seconds, ``lidar``: the input's status, sensing/velodyne/decoder.py;
    ``measured``: the track speeds' V and omega)."""
    s = lidar or {}
    seen = fv.objects_xy_m
    nearest = float(seen[:, 0].min()) if len(seen) else float("nan")
    offset = s.get("clock_offset_s", float("nan"))
    log.write(
        f"{t_unix:.3f},{capture_unix:.3f},{counter},{fv.verdict.name},"
        f"{fv.object_distance_m:.3f},{fv.protective_length_m:.3f},"
        f"{fv.warning_length_m:.3f},{fv.curvature_1pm:.4f},{fv.object_cells},"
        f"{fv.remembered_cells},{fv.returns},{dt * 1e3:.2f},"
        f"{s.get('packets', '')},{s.get('dropped', '')},{offset:.6f},"
        f"{s.get('clock_drift_ppm', float('nan')):.1f},{int(bool(s.get('clock_trusted')))},"
        f"{len(seen)},{nearest:.3f},{memory_cells},{measured[0]:.4f},{measured[1]:.5f}\n"
    )
