"""The guard process's core (turner/guard.py GuardNode) with the real DBC and
the receiver's E2E state machine; the LiDAR frames are the bench's real ray
caster (bench/lidar.py) on a generated plant."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dbc import e2e_profile, load_database
from plc.config import TurnerConfig
from safety.e2e import E2EReceiver, E2ESender, E2EStatus
from turner.guard import GuardNode

pytestmark = pytest.mark.hazard("H16")

DB = load_database()
GUARD = DB.get_message_by_name("Guard_Status")
MCU = DB.get_message_by_name("MCU_Status")


def _receiver() -> E2EReceiver:
    return E2EReceiver(**e2e_profile(GUARD), sync_counter=1)


def _decode(data: bytes) -> dict:
    return GUARD.decode(data, decode_choices=True)


@pytest.fixture(scope="module")
def frames():
    """Two frames from the demo plant's start pose (the approach is empty) and
    one with a person standing 4 m ahead of the front."""
    from bench.guard_scene import PERSON_STANDING
    from bench.lidar import Lidar, MovingObject, Scene, pose_on_ground
    from bench.plants import generate
    from nav.windrows.mapping import Mount

    plant = generate(1, "demo")
    scene = Scene(plant)
    lidar = Lidar(mount=Mount.from_config(TurnerConfig().lidar), seed=1)
    x, y, yaw = plant.start_pose
    pos, att = pose_on_ground(plant, x, y, yaw)
    empty = lidar.scan(scene, pos, att).points_m
    ahead = 2.5 + 4.0
    px, py = x + ahead * math.cos(yaw), y + ahead * math.sin(yaw)
    z = float(plant.height_m(np.array([px]), np.array([py]))[0])
    person = MovingObject(PERSON_STANDING, px, py, z, yaw)
    with_person = lidar.scan(scene, pos, att, [person]).points_m
    return empty, with_person


def test_no_frame_yet_is_fault_and_frames_are_e2e_valid():
    node = GuardNode(TurnerConfig())
    rx = _receiver()
    data = node.status_frame(0.0)
    assert rx.check(data) in (E2EStatus.SYNC, E2EStatus.OK)
    assert _decode(data)["GuardState"] == "FAULT"


def test_clear_then_object_then_lost_frames(frames):
    empty, with_person = frames
    cfg = TurnerConfig()
    node = GuardNode(cfg)
    # The machine stands: MCU_Status (E2E-protected, as on the bus) says 0 m/s.
    values = {s.name: 0 for s in MCU.signals}
    mcu = E2ESender(**{k: v for k, v in e2e_profile(MCU).items() if k != "length"})
    node.on_can(MCU.frame_id, mcu.protect(MCU.encode(values)), 0.0)
    node.on_frame(1, empty, 0.05)
    node.on_frame(2, empty, 0.15)
    assert _decode(node.status_frame(0.2))["GuardState"] == "CLEAR"
    node.on_frame(3, with_person, 0.25)
    node.on_frame(4, with_person, 0.35)  # confirmed in two frames
    d = _decode(node.status_frame(0.4))
    assert d["GuardState"] == "WARNING"
    assert d["ObjectDistance"] == pytest.approx(4.0, abs=0.4)
    assert d["FrameCounter"] == 4
    # No LiDAR frame for longer than guard.frame_timeout_s: FAULT.
    late = 0.35 + cfg.guard.frame_timeout_s + 0.01
    assert _decode(node.status_frame(late))["GuardState"] == "FAULT"


def test_no_valid_speed_sizes_the_field_for_full_speed(frames):
    empty, _ = frames
    cfg = TurnerConfig()
    node = GuardNode(cfg)
    bad = bytearray(8)  # wrong CRC: ignored
    node.on_can(MCU.frame_id, bytes(bad), 0.0)
    fv, _ = node.on_frame(1, empty, 0.1)
    v = cfg.limits.drum_off.max_linear_mps
    expected = (
        v * cfg.guard.reaction_time_s + v * v / (2 * cfg.stop.decel_mps2) + cfg.guard.margin_m
    )
    assert fv.protective_length_m == pytest.approx(expected)


@pytest.mark.parametrize(
    ("fault", "status"), [("crc", E2EStatus.WRONG_CRC), ("freeze", E2EStatus.REPEATED)]
)
def test_console_faults_break_the_e2e_stream(fault, status):
    node = GuardNode(TurnerConfig())
    rx = _receiver()
    for t in (0.0, 0.05):
        rx.check(node.status_frame(t))
    assert node.control(f"{fault} 1", 0.1).startswith("OK")
    got = [rx.check(node.status_frame(0.1 + 0.05 * i)) for i in range(1, 4)]
    assert status in got
    assert node.control("silent 1", 2.0).startswith("OK")
    assert node.status_frame(2.5) is None
    assert node.control("bogus", 0.0).startswith("ERR")
