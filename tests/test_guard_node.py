"""The guard process's core (guard/node.py GuardNode) with the real DBC and
the receiver's E2E state machine; the LiDAR frames are the bench's real ray
caster (sim/lidar.py, the VLP-32C's beams) on a generated plant, and on
loopback UDP the bench's sensor's own packets (sim/velodyne.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dbc import e2e_profile, load_database
from guard.node import GuardNode
from plc.config import TurnerConfig
from safety.e2e import E2EReceiver, E2ESender, E2EStatus

pytestmark = pytest.mark.hazard("H16")

DB = load_database()
GUARD = DB.get_message_by_name("Guard_Status")
MCU = DB.get_message_by_name("MCU_Status")


def _receiver() -> E2EReceiver:
    return E2EReceiver(**e2e_profile(GUARD), sync_counter=1)


def _decode(data: bytes) -> dict:
    return GUARD.decode(data, decode_choices=True)


@pytest.fixture(scope="module")
def demo():
    """The demo plant and its scene (the BVH, once)."""
    from sim.lidar import Scene
    from sim.plants import generate

    plant = generate(1, "demo")
    return plant, Scene(plant)


@pytest.fixture(scope="module")
def frames(demo):
    """Two frames from the demo plant's start pose (the approach is empty) and
    one with a person standing 4 m ahead of the front."""
    from sensing.lidar_mount import Mount
    from sim.guard_scene import PERSON_STANDING
    from sim.lidar import Lidar, MovingObject, Vlp32cParams, pose_on_ground

    plant, scene = demo
    lidar = Lidar(Vlp32cParams(), mount=Mount.from_config(TurnerConfig().lidar), seed=1)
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


# -- the judging path: bad stamps, a judge that dies, the frame counter ----------------


def _stand(node: GuardNode, t_s: float) -> None:
    """MCU_Status (E2E-protected, as on the bus): the machine stands."""
    values = {s.name: 0 for s in MCU.signals}
    mcu = E2ESender(**{k: v for k, v in e2e_profile(MCU).items() if k != "length"})
    node.on_can(MCU.frame_id, mcu.protect(MCU.encode(values)), t_s)


@pytest.mark.parametrize("stamp", [math.nan, math.inf, -math.inf, "future", "stale"])
def test_a_frame_with_a_bad_capture_time_is_not_judged(frames, stamp):
    """A capture time that is no number, lies in the future or is older than
    guard.frame_timeout_s is a bad frame: not judged, the frame counter stays,
    and the timeout runs on from the last good frame to FAULT."""
    empty, _ = frames
    cfg = TurnerConfig()
    node = GuardNode(cfg)
    _stand(node, 0.0)
    wall = 1.0e9
    for i, t in enumerate((0.05, 0.15)):
        assert node.on_stamped_frame(i, wall + t, empty, wall + t, t) is not None
    assert _decode(node.status_frame(0.2))["GuardState"] == "CLEAR"
    bad = {
        "future": wall + 5.0,
        "stale": wall - cfg.guard.frame_timeout_s - 0.1,
    }.get(stamp, stamp)
    t = 0.15
    while t < 0.15 + cfg.guard.frame_timeout_s + 0.2:
        t += 0.1
        assert node.on_stamped_frame(9, bad, empty, wall + t, t) is None
        d = _decode(node.status_frame(t))
        assert d["FrameCounter"] == 2  # nothing new was judged
    assert d["GuardState"] == "FAULT"
    assert node.bad_frames >= 6
    # A good frame again is judged again.
    assert node.on_stamped_frame(10, wall + t, empty, wall + t, t) is not None
    assert _decode(node.status_frame(t))["FrameCounter"] == 3


def test_the_capture_time_bounds_are_inclusive():
    """A frame stamped exactly guard.clock_tolerance_s ahead of the guard's
    clock, or exactly guard.frame_timeout_s old, is still judged; beyond
    either, it is a bad frame. Its capture counts on the monotonic clock, a
    future stamp as now."""
    g = TurnerConfig().guard
    node = GuardNode(TurnerConfig())
    tol, late = g.clock_tolerance_s, g.frame_timeout_s
    assert node.capture_time_s(tol, 0.0, 10.0) == 10.0
    assert node.capture_time_s(math.nextafter(tol, 1.0), 0.0, 10.0) is None
    assert node.capture_time_s(-late, 0.0, 10.0) == 10.0 - late
    assert node.capture_time_s(math.nextafter(-late, -1.0), 0.0, 10.0) is None
    assert node.capture_time_s(-0.125, 0.0, 10.0) == 9.875


def test_a_frame_time_that_is_no_number_never_leaves_the_verdict_standing(frames):
    """Turning (the memory moves on an arc), a frame at a time that is no
    number is refused with an error, and the last good frame still ages: no
    frame for guard.frame_timeout_s is FAULT, not the last CLEAR for ever."""
    empty, _ = frames
    node = GuardNode(TurnerConfig())
    values = {s.name: 0 for s in MCU.signals} | {"LeftTrackSpeed": 0.3, "RightTrackSpeed": 0.5}
    mcu = E2ESender(**{k: v for k, v in e2e_profile(MCU).items() if k != "length"})
    node.on_can(MCU.frame_id, mcu.protect(MCU.encode(values)), 0.0)
    node.on_frame(1, empty, 0.05)
    node.on_frame(2, empty, 0.1)
    assert _decode(node.status_frame(0.1))["GuardState"] == "CLEAR"
    try:
        node.on_frame(3, empty, math.nan)
        refused = False
    except ValueError:
        refused = True
    assert _decode(node.status_frame(5.0))["GuardState"] == "FAULT"
    assert refused


def test_the_frame_counter_counts_the_frames_judged(frames):
    """Guard_Status.FrameCounter advances by one exactly when a new frame was
    judged, whatever counter the sensor's stream gives its frames."""
    empty, _ = frames
    node = GuardNode(TurnerConfig())
    _stand(node, 0.0)
    seen = []
    for t in (0.05, 0.1, 0.15, 0.2):
        node.on_frame(7, empty, t)  # the stream repeats its counter
        seen.append(_decode(node.status_frame(t))["FrameCounter"])
        seen.append(_decode(node.status_frame(t + 0.01))["FrameCounter"])
    assert seen == [1, 1, 2, 2, 3, 3, 4, 4]


class _Sensor:
    """The bench's VLP-32C (sim/velodyne.py) at the demo plant's start pose,
    sending real UDP packets to the guard's reader."""

    def __init__(self, demo, ports: dict[str, int]) -> None:
        import time

        from sensing.lidar_mount import Mount
        from sim.lidar import Lidar, Vlp32cParams, pose_on_ground
        from sim.velodyne import VelodyneSender, Vlp32cSim

        plant, scene = demo
        lidar = Lidar(Vlp32cParams(), Mount.from_config(TurnerConfig().lidar), seed=2)
        self.pose = pose_on_ground(plant, *plant.start_pose)
        sender = VelodyneSender("127.0.0.1", ports["data"], ports["position"])
        self.phase = time.time()
        self.sim = Vlp32cSim(lidar, scene, sender, (48.2, 16.4), phase_unix=self.phase - 0.002)
        self.sim.tick(time.time(), *self.pose)  # the stream starts

    def turns(self, n: int, clock_offset_s: float = 0.0) -> None:
        """``n`` turns, in real time (each one's packets when the head passes the cut)."""
        import time

        self.sim.clock_offset_s = clock_offset_s
        for _ in range(n):
            k = math.floor((time.time() - self.phase) / 0.1) + 1
            time.sleep(max(0.0, self.phase + 0.1 * k - time.time()))
            self.sim.tick(time.time(), *self.pose)

    def close(self) -> None:
        self.sim.close()


def _serve(node: GuardNode, demo):
    """The guard's reader thread (guard/frames.py) on loopback UDP ports, and
    the bench's sensor sending to them, as `turner guard` runs on the bench."""
    import threading
    import time

    from guard.frames import LidarInput, judge_frames
    from sensing.velodyne.decoder import Vlp32cDecoder

    stop = threading.Event()
    t0 = time.monotonic()
    ports: dict[str, int] = {}
    bound = threading.Event()
    decoder = Vlp32cDecoder()

    def ready(p):
        ports.update(p)
        bound.set()

    reader = threading.Thread(
        target=judge_frames,
        args=(node, LidarInput("127.0.0.1", 0, 0), None, stop, t0, decoder, ready),
        daemon=True,
    )
    reader.start()
    assert bound.wait(5.0)
    return _Sensor(demo, ports), stop, reader, t0, decoder


def _wait_judged(node: GuardNode, n: int) -> None:
    import time

    deadline = time.monotonic() + 10.0
    while node.frame_counter < n and time.monotonic() < deadline:
        time.sleep(0.01)
    assert node.frame_counter >= n


def test_a_jumping_sensor_clock_ends_in_fault_not_the_last_clear(demo):
    """The sensor's clock jumps (its packets' timestamps 20 minutes ahead of
    the receiver's clock): the guard goes on reading (its judging path does not
    die), refuses those frames' capture times, and its Guard_Status turns FAULT
    within guard.frame_timeout_s; the last CLEAR does not stand. The clock
    back: judged again. The input counts the leaps and drops no packet."""
    import time

    cfg = TurnerConfig()
    node = GuardNode(cfg)
    sensor, stop, reader, t0, decoder = _serve(node, demo)
    try:
        _stand(node, time.monotonic() - t0)
        sensor.turns(3)
        _wait_judged(node, 2)
        assert _decode(node.status_frame(time.monotonic() - t0))["GuardState"] == "CLEAR"
        judged = node.frame_counter
        sensor.turns(int((cfg.guard.frame_timeout_s + 0.3) / 0.1), clock_offset_s=1200.0)
        time.sleep(0.05)
        d = _decode(node.status_frame(time.monotonic() - t0))
        assert d["GuardState"] == "FAULT"
        assert d["FrameCounter"] <= judged + 1  # the frame across the jump at most
        assert reader.is_alive() and node.bad_frames >= 4
        # The clock recovers: the next good frames are judged.
        sensor.turns(3)
        _wait_judged(node, judged + 2)
        _stand(node, time.monotonic() - t0)
        assert _decode(node.status_frame(time.monotonic() - t0))["GuardState"] == "CLEAR"
        c = decoder.counters
        assert c.clock_jumps == 2 and c.dropped == 0 and c.frames >= 8
        assert decoder.clock.jumps >= 1
    finally:
        stop.set()
        sensor.close()


class _BreakingJudge(GuardNode):
    """The guard whose judging raises on a chosen frame: stands for any error
    on the judging path (a real one cannot be provoked from outside once the
    stamps are checked)."""

    break_on = 3

    def on_frame(self, counter, points_sensor_m, now_s):
        if counter == self.break_on:
            raise ZeroDivisionError("float division by zero")
        return super().on_frame(counter, points_sensor_m, now_s)


def test_an_error_on_the_judging_path_latches_fault(frames, demo):
    """An exception while judging a frame ends the reader: Guard_Status is
    FAULT from then on (E2E-valid, so the PLC reads it as the guard's word),
    never the last verdict, even while that verdict is still fresh."""
    import time

    empty, _ = frames
    node = _BreakingJudge(TurnerConfig())
    rx = _receiver()
    sensor, stop, reader, t0, _ = _serve(node, demo)
    try:
        _stand(node, time.monotonic() - t0)
        sensor.turns(3)  # frames 0 (the stream's partial first), 1, 2
        _wait_judged(node, 2)
        assert _decode(node.status_frame(time.monotonic() - t0))["GuardState"] == "CLEAR"
        sensor.turns(1)  # frame 3: the judge breaks
        reader.join(5.0)
        assert not reader.is_alive()
        assert node.failed is not None and "ZeroDivisionError" in node.failed
        for _ in range(3):
            data = node.status_frame(time.monotonic() - t0)
            assert rx.check(data) in (E2EStatus.SYNC, E2EStatus.OK)
            assert _decode(data)["GuardState"] == "FAULT"
        # Frames still arriving (a reader restarted by hand) judge nothing any more.
        assert node.on_stamped_frame(4, time.time(), empty, time.time(), 1.0) is None
    finally:
        stop.set()
        sensor.close()
