"""Point clouds in and out: PLY and PCD (plyfile, pypcd4), LAS and LAZ (laspy + lazrs).

Coordinates stay float64 from the file to the arrays (a UTM northing needs
about 10 significant digits for millimetres; float32 has 7). Every reader
checks what it got, so a bad file is refused with a message that says what
is wrong, never half-read: an empty, truncated or corrupt file, a cloud
without x/y/z, NaN or infinite coordinates, coordinates no map in metres
has (beyond 10 000 km, or a cloud wider than 20 km: a wrong unit or a
corrupt header). Writers write to a temporary file beside the target and
rename it, so a crash leaves no half-written cloud.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

SUFFIXES = (".ply", ".pcd", ".las", ".laz")
MAX_ABS_COORD_M = 1.0e7  # UTM northings reach 10 000 km; nothing in metres goes further
MAX_ABS_Z_M = 1.0e4
MAX_EXTENT_M = 20_000.0  # a compost plant is a few hundred metres


class CloudError(ValueError):
    """A cloud file that cannot be used (the message names the file and the problem)."""


def read_cloud(path: str | Path, allow_nonfinite: bool = False) -> np.ndarray:
    """(N, 3) float64 x, y, z from a PLY, PCD, LAS or LAZ file, validated.

    ``allow_nonfinite``: a raw sensor scan, where NaN marks a beam without a
    return: those rows are kept for the caller to drop (and count), and the
    range checks apply to the finite rows only."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in SUFFIXES:
        raise CloudError(f"{path}: unknown cloud format {suffix!r} (use {', '.join(SUFFIXES)})")
    if not path.is_file():
        raise CloudError(f"{path}: no such file")
    if path.stat().st_size == 0:
        raise CloudError(f"{path}: the file is empty")
    try:
        if suffix == ".ply":
            xyz = _read_ply(path)
        elif suffix == ".pcd":
            xyz = _read_pcd(path)
        else:
            xyz = _read_las(path)
    except CloudError:
        raise
    except MemoryError:
        raise CloudError(f"{path}: too large to read into memory") from None
    except Exception as err:  # noqa: BLE001 - each library raises its own kinds
        raise CloudError(
            f"{path}: not a readable {suffix[1:].upper()} cloud, truncated or corrupt "
            f"({_short(err)})"
        ) from None
    if allow_nonfinite:
        finite = np.isfinite(xyz).all(axis=1)
        if finite.any():
            validate(xyz[finite], str(path))
        return xyz
    return validate(xyz, str(path))


def _short(err: BaseException) -> str:
    text = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
    return text[:200]


_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}  # fmt: skip


def _read_ply_fast(path: Path) -> np.ndarray | None:
    """A binary PLY whose only element is the vertices, with scalar properties:
    mapped when they are x, y, z doubles, else read in one np.fromfile; None
    for anything else (plyfile reads that)."""
    with open(path, "rb") as fh:
        head = fh.read(4096)
    end = head.find(b"end_header\n")
    if not head.startswith(b"ply") or end < 0:
        return None
    lines = head[:end].decode("ascii", "replace").splitlines()
    fmt = next((ln.split()[1] for ln in lines if ln.startswith("format ")), "")
    order = {"binary_little_endian": "<", "binary_big_endian": ">"}.get(fmt)
    elements = [ln.split() for ln in lines if ln.startswith("element ")]
    if order is None or len(elements) != 1 or elements[0][1] != "vertex":
        return None
    count = int(elements[0][2])
    fields = []
    for ln in lines:
        parts = ln.split()
        if parts[:1] == ["property"]:
            if len(parts) != 3 or parts[1] not in _PLY_TYPES:
                return None  # a list property: plyfile
            fields.append((parts[2], order + _PLY_TYPES[parts[1]]))
    dtype = np.dtype(fields)
    names = [f for f, _ in fields]
    missing = [c for c in "xyz" if c not in names]
    if missing:
        raise CloudError(f"{path}: PLY vertices lack {', '.join(missing)}")
    offset = end + len("end_header\n")
    if path.stat().st_size < offset + count * dtype.itemsize:
        raise CloudError(
            f"{path}: not a readable PLY cloud, truncated or corrupt (the header declares "
            f"{count} vertices, the file holds fewer)"
        )
    if names == ["x", "y", "z"] and dtype == np.dtype([(c, "<f8") for c in "xyz"]):
        if count == 0:
            return np.zeros((0, 3))
        # Mapped, not read: the page cache's pages are the array (copy on
        # write, private to this process), so a 20 M point cloud costs no copy.
        return np.memmap(path, dtype="<f8", mode="c", offset=offset, shape=(count, 3))
    data = np.fromfile(path, dtype=dtype, count=count, offset=offset)
    return np.column_stack([np.asarray(data[c], dtype=np.float64) for c in "xyz"])


def _read_ply(path: Path) -> np.ndarray:
    fast = _read_ply_fast(path)
    if fast is not None:
        return fast
    from plyfile import PlyData

    data = PlyData.read(str(path))
    names = [el.name for el in data.elements]
    if "vertex" not in names:
        raise CloudError(f"{path}: PLY without a vertex element (has {', '.join(names) or 'none'})")
    vertex = data["vertex"]
    props = {p.name for p in vertex.properties}
    missing = [c for c in "xyz" if c not in props]
    if missing:
        raise CloudError(f"{path}: PLY vertices lack {', '.join(missing)}")
    v = vertex.data
    return np.column_stack([np.asarray(v[c], dtype=np.float64) for c in "xyz"])


def _read_pcd(path: Path) -> np.ndarray:
    from pypcd4 import PointCloud

    pc = PointCloud.from_path(path)
    fields = list(pc.fields)
    missing = [c for c in "xyz" if c not in fields]
    if missing:
        raise CloudError(f"{path}: PCD without field(s) {', '.join(missing)}")
    return np.asarray(pc.numpy(("x", "y", "z")), dtype=np.float64).reshape(-1, 3)


def _read_las(path: Path) -> np.ndarray:
    import laspy

    with laspy.open(str(path)) as reader:
        declared = int(reader.header.point_count)
        las = reader.read()
    if len(las.points) != declared:
        raise CloudError(
            f"{path}: header declares {declared} points, the file holds {len(las.points)}"
        )
    return np.column_stack(
        [
            np.asarray(las.x, dtype=np.float64),
            np.asarray(las.y, dtype=np.float64),
            np.asarray(las.z, dtype=np.float64),
        ]
    )


def validate(xyz: np.ndarray, where: str = "cloud") -> np.ndarray:
    """The cloud itself, or CloudError: no points, non-finite or absurd coordinates."""
    xyz = np.asarray(xyz, dtype=np.float64)
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise CloudError(f"{where}: expected N x 3 coordinates, got shape {xyz.shape}")
    if len(xyz) == 0:
        raise CloudError(f"{where}: the cloud has no points")
    lo, hi = xyz.min(axis=0), xyz.max(axis=0)  # NaN and inf show here: one pass each
    if not (np.isfinite(lo).all() and np.isfinite(hi).all()):
        finite = np.isfinite(xyz).all(axis=1)
        bad = int((~finite).sum())
        first = int(np.flatnonzero(~finite)[0])
        raise CloudError(
            f"{where}: {bad} of {len(xyz)} points have NaN or infinite coordinates "
            f"(the first is point {first}); remove them (no-return values) before detection"
        )
    if (
        max(abs(lo[0]), abs(hi[0]), abs(lo[1]), abs(hi[1])) > MAX_ABS_COORD_M
        or max(abs(lo[2]), abs(hi[2])) > MAX_ABS_Z_M
    ):
        raise CloudError(
            f"{where}: coordinates out of range (x {lo[0]:.6g}..{hi[0]:.6g}, "
            f"y {lo[1]:.6g}..{hi[1]:.6g}, z {lo[2]:.6g}..{hi[2]:.6g}): a map in metres "
            "(UTM or local) is expected"
        )
    extent = float(max(hi[0] - lo[0], hi[1] - lo[1]))
    if extent > MAX_EXTENT_M:
        raise CloudError(
            f"{where}: the cloud spans {extent / 1000:.1f} km; a compost plant spans a few "
            "hundred metres (a wrong unit, or stray points far away?)"
        )
    return xyz


def _atomic_target(path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    return path.with_name(f".{path.name}.tmp-{os.getpid()}")


def write_cloud(path: str | Path, xyz: np.ndarray) -> Path:
    """Write (N, 3) float64 points; the format follows the suffix (PLY keeps float64,
    PCD float64 fields, LAS/LAZ millimetre integers around the cloud's minimum)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in SUFFIXES:
        raise CloudError(f"{path}: unknown cloud format {suffix!r} (use {', '.join(SUFFIXES)})")
    xyz = np.ascontiguousarray(xyz, dtype=np.float64)
    tmp = _atomic_target(path)
    try:
        if suffix == ".ply":
            from plyfile import PlyData, PlyElement

            v = np.empty(len(xyz), dtype=[("x", "f8"), ("y", "f8"), ("z", "f8")])
            v["x"], v["y"], v["z"] = xyz[:, 0], xyz[:, 1], xyz[:, 2]
            PlyData([PlyElement.describe(v, "vertex")], text=False).write(str(tmp))
        elif suffix == ".pcd":
            from pypcd4 import PointCloud

            pc = PointCloud.from_points(xyz, ("x", "y", "z"), (np.float64, np.float64, np.float64))
            pc.save(tmp)
        else:
            import laspy

            header = laspy.LasHeader(point_format=3, version="1.2")
            header.offsets = np.floor(xyz.min(axis=0))
            header.scales = np.array([0.001, 0.001, 0.001])
            las = laspy.LasData(header)
            las.x, las.y, las.z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
            las.write(str(tmp), do_compress=suffix == ".laz")
        tmp.replace(path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def write_text_atomic(path: str | Path, text: str) -> Path:
    """Write a text file through a temporary file and a rename."""
    path = Path(path)
    tmp = _atomic_target(path)
    try:
        tmp.write_text(text)
        tmp.replace(path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path
