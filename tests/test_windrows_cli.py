"""`turner windrows` and `turner route` on bad input: a one-line message, exit 2, nothing written.

Through the real command entry point (turner.cli.main), in this process.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from plyfile import PlyData, PlyElement

from nav.windrows.geojson import write_windrows
from sensing.cloud_io import write_cloud
from sim.plants import generate, sample_cloud
from tests.windrow_truth import windrows_from_truth
from turner.cli import main


def _run(capsys, *argv: str) -> tuple[int, str]:
    rc = main(list(argv))
    err = capsys.readouterr().err.strip().splitlines()
    return rc, (err[-1] if err else "")


def _ply(path, xyz) -> None:
    v = np.empty(len(xyz), dtype=[("x", "f8"), ("y", "f8"), ("z", "f8")])
    v["x"], v["y"], v["z"] = xyz.T
    PlyData([PlyElement.describe(v, "vertex")]).write(str(path))


@pytest.fixture(scope="module")
def short_site(tmp_path_factory):
    d = tmp_path_factory.mktemp("site")
    plant = generate(0, "short")
    files = plant.write(d)
    write_windrows(d / "windrows.geojson", windrows_from_truth(plant), [])
    x, y, yaw = plant.start_pose
    start = f"{x + plant.origin_xy[0]!r},{y + plant.origin_xy[1]!r},{yaw!r}"
    return d, files["site"], start, plant


def test_detect_writes_geojson_and_plot(tmp_path, capsys):
    plant = generate(0, "short")
    write_cloud(tmp_path / "c.laz", sample_cloud(plant, points_per_m2=20))
    rc = main(
        [
            "windrows",
            "detect",
            str(tmp_path / "c.laz"),
            "--out",
            str(tmp_path / "w.geojson"),
            "--plot",
            str(tmp_path / "m.png"),
            "--quiet",
        ]
    )
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "2 windrows" in out
    assert len(json.loads((tmp_path / "w.geojson").read_text())["features"]) == 2
    assert (tmp_path / "m.png").stat().st_size > 20_000


@pytest.mark.parametrize(
    ("name", "make", "message"),
    [
        ("empty", lambda p: p.write_bytes(b""), "the file is empty"),
        ("truncated", lambda p: p.write_bytes(_good_bytes(p)[:-40]), "truncated or corrupt"),
        (
            "corrupt",
            lambda p: p.write_bytes(b"ply\nformat binary\x00garbage"),
            "truncated or corrupt",
        ),
        (
            "nan",
            lambda p: _ply(p, np.array([[5e5, 5.3e6, 400.0], [np.nan, 5.3e6, 400.0]])),
            "NaN or infinite",
        ),
        (
            "absurd",
            lambda p: _ply(p, np.array([[5e5, 5.3e6, 400.0], [5e5, 7e12, 400.0]])),
            "out of range",
        ),
        ("no windrow", lambda p: _ply(p, _flat_yard()), "no windrow in the cloud"),
    ],
)
def test_detect_refuses_bad_clouds(tmp_path, capsys, name, make, message):
    cloud = tmp_path / "bad.ply"
    make(cloud)
    out = tmp_path / "w.geojson"
    rc, err = _run(
        capsys,
        "windrows",
        "detect",
        str(cloud),
        "--out",
        str(out),
        "--plot",
        str(tmp_path / "m.png"),
        "--quiet",
    )
    assert rc == 2, name
    assert err.startswith("turner windrows: ") and message in err, err
    assert not out.exists() and not (tmp_path / "m.png").exists()
    assert list(tmp_path.iterdir()) == [cloud]  # no temporary file left either


def _good_bytes(path) -> bytes:
    _ply(
        path,
        np.column_stack([np.arange(100.0) + 5e5, np.arange(100.0) + 5.3e6, np.full(100, 400.0)]),
    )
    return path.read_bytes()


def _flat_yard() -> np.ndarray:
    rng = np.random.default_rng(0)
    xy = rng.uniform(0, 50, (20_000, 2))
    return np.column_stack(
        [xy + [5e5, 5.3e6], 400.0 + 0.03 * xy[:, 0] + rng.normal(0, 0.01, len(xy))]
    )


def test_route_plan_writes_a_route(short_site, tmp_path, capsys):
    d, site, start, _plant = short_site
    out = tmp_path / "route.geojson"
    rc = main(
        [
            "route",
            "plan",
            str(d / "windrows.geojson"),
            "--select",
            "1",
            "--start",
            start,
            "--boundary",
            str(site),
            "--out",
            str(out),
            "--plot",
            str(tmp_path / "r.png"),
        ]
    )
    assert rc == 0, capsys.readouterr()
    data = json.loads(out.read_text())
    assert data["route"]["checks"]["violations"] == []
    assert [f["properties"]["kind"] for f in data["features"]][:5] == [
        "approach",
        "lead_in",
        "windrow",
        "lead_out",
        "run_out",
    ]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--select", "9"], "windrow 9 does not exist (the map has 1, 2)"),
        (["--select", "one"], "--select: expected windrow ids"),
        (["--start", "1,2"], "--start: expected X,Y,YAW"),
        (["--start", "0,0,0"], "is outside the boundary"),
        (["--park", "nan,1,0"], "--park: expected X,Y,YAW"),
    ],
)
def test_route_plan_refuses_bad_requests(short_site, tmp_path, capsys, args, message):
    d, site, start, _plant = short_site
    out = tmp_path / "route.geojson"
    base = {"--select": "1", "--start": start}
    for k, v in zip(args[::2], args[1::2], strict=True):
        base[k] = v
    argv = [
        "route",
        "plan",
        str(d / "windrows.geojson"),
        "--boundary",
        str(site),
        "--out",
        str(out),
    ]
    for k, v in base.items():
        argv += [k, v]
    rc, err = _run(capsys, *argv)
    assert rc == 2
    assert err.startswith("turner route: ") and message in err, err
    assert not out.exists()


def test_route_plan_names_the_windrow_a_tight_boundary_blocks(short_site, tmp_path, capsys):
    d, _site, start, plant = short_site
    from shapely.geometry import Point, Polygon, mapping

    w = windrows_from_truth(plant)
    hull = Polygon(np.vstack([x.base_outline for x in w])).convex_hull.buffer(3.0)
    sx, sy = (float(v) for v in start.split(",")[:2])
    tight = hull.union(Point(sx, sy).buffer(9.5))
    (tmp_path / "tight.geojson").write_text(json.dumps(mapping(tight)))
    out = tmp_path / "route.geojson"
    rc, err = _run(
        capsys,
        "route",
        "plan",
        str(d / "windrows.geojson"),
        "--select",
        "1",
        "--start",
        start,
        "--boundary",
        str(tmp_path / "tight.geojson"),
        "--out",
        str(out),
    )
    assert rc == 2
    assert "windrow 1 cannot be turned" in err and "the boundary" in err, err
    assert not out.exists()


def test_bad_windrows_file_and_site(tmp_path, capsys, short_site):
    d, site, start, _plant = short_site
    (tmp_path / "w.geojson").write_text('{"type": "FeatureCollection", "features": []}')
    rc, err = _run(
        capsys,
        "route",
        "plan",
        str(tmp_path / "w.geojson"),
        "--select",
        "1",
        "--start",
        start,
        "--boundary",
        str(site),
        "--out",
        str(tmp_path / "r.geojson"),
    )
    assert rc == 2 and "holds no windrow" in err
    (tmp_path / "s.geojson").write_text("{not json")
    rc, err = _run(
        capsys,
        "route",
        "plan",
        str(d / "windrows.geojson"),
        "--select",
        "1",
        "--start",
        start,
        "--boundary",
        str(tmp_path / "s.geojson"),
        "--out",
        str(tmp_path / "r.geojson"),
    )
    assert rc == 2 and "not valid JSON" in err


def test_map_refuses_bad_poses_and_scans(tmp_path, capsys):
    scans = tmp_path / "scans"
    scans.mkdir()
    write_cloud(scans / "10.000.pcd", np.array([[5.0, 0.0, 0.0], [6.0, 1.0, 0.0]]))
    (tmp_path / "poses.csv").write_text("t_s,x_m,y_m,yaw_rad\n0,0,0,0\nbad,1,1,0\n")
    out = tmp_path / "map.ply"
    rc, err = _run(
        capsys,
        "windrows",
        "map",
        str(scans),
        "--poses",
        str(tmp_path / "poses.csv"),
        "--out",
        str(out),
    )
    assert rc == 2 and "line 3: not a number" in err, err
    (tmp_path / "poses.csv").write_text("t_s,x_m,y_m,yaw_rad\n0,0,0,0\n1,1,1,0\n")
    rc, err = _run(
        capsys,
        "windrows",
        "map",
        str(scans),
        "--poses",
        str(tmp_path / "poses.csv"),
        "--out",
        str(out),
    )
    assert rc == 2 and "no scan lies within the poses' time span" in err, err
    rc, err = _run(
        capsys,
        "windrows",
        "map",
        str(tmp_path / "none"),
        "--poses",
        str(tmp_path / "poses.csv"),
        "--out",
        str(out),
    )
    assert rc == 2 and "no such folder" in err, err
    assert not out.exists()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--points", "many"], "--points/--anchor-points: expected numbers"),
        (["--anchor-points", "x"], "--points/--anchor-points: expected numbers"),
        (["--points", "500"], "sizes of at least 10000"),
        (["--repeat", "0"], "--repeat: 1..10"),
    ],
)
def test_perf_windrows_refuses_bad_arguments(capsys, args, message):
    rc, err = _run(capsys, "perf", "windrows", *args)
    assert rc == 2
    assert message in err
