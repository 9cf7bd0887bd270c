"""The MCU simulator: the manufacturer's side of the handoff, strict.

In-process tests run McuSimulator under a virtual clock with the frames
passing over real python-can `virtual` buses and encoded with the real DBC.
One test runs `turner hub` + `turner mcu-sim` as real processes.
"""

from __future__ import annotations

import csv
import itertools
import time

import can
import cantools
import pytest

from bench.procs import ProcessGroup, start_hub
from dbc import cycle_time_s, e2e_profile, load_database
from dbc.contract import McuMode, SwitchState
from safety.e2e import ACCEPTED, E2EReceiver, E2ESender, E2EStatus, protect
from sim.mcu import McuParams, McuSimulator
from sim.plant import Plant, PlantParams

DB = load_database()
DRIVE = DB.get_message_by_name("PLC_DriveCommand")
STATUS = DB.get_message_by_name("MCU_Status")
PANEL = DB.get_message_by_name("IO_Panel")
STATUS_CYCLE_S = cycle_time_s(STATUS)
DRIVE_E2E, STATUS_E2E, PANEL_E2E = (e2e_profile(m) for m in (DRIVE, STATUS, PANEL))
_channels = itertools.count()


def drive_payload(request: bool, left: float = 0.0, right: float = 0.0, drum: float = 0.0):
    return DRIVE.encode(
        {s.name: 0 for s in DRIVE.signals}
        | {
            "RemoteRequest": int(request),
            "PlcMode": 2 if request else 0,
            "LeftTrackSetpoint": left,
            "RightTrackSetpoint": right,
            "DrumSetpoint": drum,
        }
    )


class FakePlc:
    """What the PLC puts on the bus: one drive command per 10 ms, E2E-protected,
    with switches to spoil it the ways the MCU must catch."""

    def __init__(self) -> None:
        self.tx = E2ESender(DRIVE_E2E["data_id"], DRIVE_E2E["ext_bit"])
        self.request = False
        self.left = self.right = self.drum = 0.0
        self.sending = False
        self.freeze_counter = False
        self.bad_crc = False
        self.dlc = DRIVE.length

    def frame(self) -> can.Message:
        raw = drive_payload(self.request, self.left, self.right, self.drum)
        if self.freeze_counter:
            data = bytearray(protect(self.tx.data_id, raw, self.tx.sequence, self.tx.ext_bit))
        else:
            data = bytearray(self.tx.protect(raw))
        if self.bad_crc:
            data[0] ^= 0x5A
        return can.Message(
            arbitration_id=DRIVE.frame_id, data=bytes(data[: self.dlc]), is_extended_id=False
        )


class Bench:
    """McuSimulator between two virtual buses, on a virtual clock (1 ms tick)."""

    def __init__(self, params: McuParams | None = None, plant: PlantParams | None = None):
        channel = f"test-mcu-{next(_channels)}"
        self.plc_bus = can.Bus(interface="virtual", channel=channel)
        self.mcu_bus = can.Bus(interface="virtual", channel=channel)
        self.sim = McuSimulator(params or McuParams(), Plant(plant or PlantParams()), db=DB)
        self.plc = FakePlc()
        self.t = 0.0
        self.ms = 0
        self.status: list[tuple[float, dict]] = []  # (time, decoded E2E-valid MCU_Status)
        self.received: list[tuple[float, can.Message]] = []
        self.status_rx = E2EReceiver(**STATUS_E2E, sync_counter=1)
        self.status_e2e: list[E2EStatus] = []
        self.last_plc_frame_s: float | None = None
        self.panel_tx = E2ESender(PANEL_E2E["data_id"], PANEL_E2E["ext_bit"])

    def close(self) -> None:
        self.plc_bus.shutdown()
        self.mcu_bus.shutdown()

    def send_panel(self, estop: SwitchState, reset: bool = False) -> None:
        raw = PANEL.encode(
            {s.name: 0 for s in PANEL.signals}
            | {
                "MaintenanceSwitch": 0,
                "EStop": int(estop),
                "ResetButton": int(reset),
                "Reserved": 0,
            }
        )
        msg = can.Message(
            arbitration_id=PANEL.frame_id, data=self.panel_tx.protect(raw), is_extended_id=False
        )
        self.plc_bus.send(msg)

    def run(self, duration_s: float) -> None:
        for _ in range(round(duration_s * 1000)):
            self.ms += 1
            self.t = self.ms / 1000
            if self.plc.sending and self.ms % 10 == 0:
                self.plc_bus.send(self.plc.frame())
                self.last_plc_frame_s = self.t
            while (msg := self.mcu_bus.recv(0)) is not None:
                self.sim.on_frame(msg, self.t)
            for frame in self.sim.tick(self.t):
                self.mcu_bus.send(frame)
            while (msg := self.plc_bus.recv(0)) is not None:
                self.received.append((self.t, msg))
                if msg.arbitration_id == STATUS.frame_id:
                    e2e = self.status_rx.check(bytes(msg.data))
                    self.status_e2e.append(e2e)
                    if e2e in ACCEPTED:
                        sig = STATUS.decode(msg.data, decode_choices=False)
                        self.status.append((self.t, sig))

    @property
    def mode(self) -> McuMode:
        return McuMode(self.status[-1][1]["McuMode"])

    def arm(self) -> None:
        """The handoff: request with zero setpoints until the MCU reports REMOTE."""
        self.plc.request, self.plc.sending = True, True
        self.plc.left = self.plc.right = self.plc.drum = 0.0
        self.run(0.25)  # the MCU's E2E state machine syncs on 15 frames first
        assert self.mode is McuMode.REMOTE

    def first_status_after(self, t_s: float, mode: McuMode) -> float | None:
        for t, sig in self.status:
            if t >= t_s and sig["McuMode"] == mode:
                return t
        return None


@pytest.fixture
def bench():
    b = Bench()
    yield b
    b.close()


def test_stock_by_default(bench):
    bench.run(1.0)
    modes = {sig["McuMode"] for _, sig in bench.status}
    assert modes == {McuMode.STOCK}
    assert all(sig["RemoteReady"] == 1 and sig["EStopActive"] == 0 for _, sig in bench.status)
    assert bench.status_e2e[0] is E2EStatus.SYNC and set(bench.status_e2e[1:]) == {E2EStatus.OK}
    assert bench.sim.left_cmd_mps == bench.sim.right_cmd_mps == bench.sim.drum_cmd_rps == 0.0
    # Each frame at its DBC cycle time: 1 s holds 50 status, 50 encoder, 100 IMU frames.
    counts = {fid: 0 for fid in (0x180, 0x181, 0x200)}
    for t, msg in bench.received:
        if t < 1.0:
            counts[msg.arbitration_id] += 1
    assert counts == {0x180: 50, 0x181: 50, 0x200: 100}


def test_request_with_nonzero_setpoints_is_refused(bench):
    bench.plc.request, bench.plc.sending = True, True
    bench.plc.left = bench.plc.right = 0.3
    bench.run(0.5)
    assert {sig["McuMode"] for _, sig in bench.status} == {McuMode.STOCK}
    assert bench.sim.counters["refused_nonzero"] >= 30  # after the 15 frames of E2E sync
    assert bench.sim.plant.state.x_m == 0.0
    # A drum-only request is refused too.
    bench.plc.left = bench.plc.right = 0.0
    bench.plc.drum = 3.0
    bench.run(0.2)
    assert bench.mode is McuMode.STOCK


def test_valid_zero_request_gives_remote(bench):
    bench.plc.request, bench.plc.sending = True, True
    bench.run(0.25)
    t_remote = bench.first_status_after(0.0, McuMode.REMOTE)
    assert t_remote is not None
    # Acknowledged in the first status frame after the first accepted request:
    # the 16th frame (15 to synchronise the E2E state machine), 160 ms.
    assert t_remote <= 0.160 + STATUS_CYCLE_S
    assert bench.mode is McuMode.REMOTE


def test_no_request_keeps_stock(bench):
    bench.plc.sending = True  # frames with RemoteRequest=0
    bench.run(0.3)
    assert bench.mode is McuMode.STOCK


def test_follows_setpoints_within_its_limits(bench):
    bench.arm()
    p = bench.sim.params
    bench.plc.left, bench.plc.right, bench.plc.drum = 0.4, 0.6, 2.0
    cmds = []
    for _ in range(600):
        bench.run(0.005)
        cmds.append(bench.sim.left_cmd_mps)
    steps = [abs(b - a) for a, b in itertools.pairwise(cmds)]
    assert max(steps) <= p.track_accel_mps2 * 0.005 + 1e-9  # its own acceleration limit
    sig = bench.status[-1][1]
    assert sig["LeftTrackSpeed"] == pytest.approx(0.4, abs=0.002)
    assert sig["RightTrackSpeed"] == pytest.approx(0.6, abs=0.002)
    assert sig["DrumSpeed"] == pytest.approx(2.0, abs=0.03)
    assert bench.sim.plant.state.yaw_rad > 0  # right faster: turning left
    # Over its limits: clipped to 1.2 m/s and 3.5 rev/s, whatever the PLC asks.
    bench.plc.left, bench.plc.right, bench.plc.drum = 2.0, -2.0, 5.0
    bench.run(4.0)
    assert bench.sim.left_cmd_mps == pytest.approx(p.max_track_speed_mps)
    assert bench.sim.right_cmd_mps == pytest.approx(-p.max_track_speed_mps)
    assert bench.sim.drum_cmd_rps == pytest.approx(p.max_drum_speed_rps)
    peak = max(abs(sig["LeftTrackSpeed"]) for _, sig in bench.status)
    assert peak <= p.max_track_speed_mps + 0.001


def test_remote_request_withdrawn_gives_stock(bench):
    bench.arm()
    bench.plc.left = bench.plc.right = 0.5
    bench.run(1.0)
    bench.plc.request = False
    t_withdraw = bench.t
    bench.run(0.1)
    t_stock = bench.first_status_after(t_withdraw, McuMode.STOCK)
    assert t_stock is not None and t_stock - t_withdraw <= 0.010 + STATUS_CYCLE_S
    assert bench.sim.left_cmd_mps == bench.sim.right_cmd_mps == 0.0


def test_plc_frames_stop_gives_stock_with_drives_zero(bench):
    bench.arm()
    bench.plc.left = bench.plc.right = 0.8
    bench.run(1.5)
    assert bench.sim.left_cmd_mps > 0.5
    bench.plc.sending = False
    t_last = bench.last_plc_frame_s
    bench.run(0.3)
    t_stock = bench.first_status_after(t_last, McuMode.STOCK)
    assert t_stock is not None
    reaction_s = t_stock - t_last
    timeout_s = bench.sim.params.plc_timeout_s
    print(f"\nPLC frames stop -> MCU_Status STOCK after {reaction_s * 1000:.1f} ms (virtual time)")
    assert timeout_s - 1e-6 <= reaction_s <= timeout_s + STATUS_CYCLE_S + 0.001
    assert bench.sim.left_cmd_mps == bench.sim.right_cmd_mps == 0.0
    # The plant's lag brakes the tracks (not an ideal stop): slowing, and stopped soon after.
    assert bench.status[-1][1]["LeftTrackSpeed"] < 0.3
    bench.run(1.0)
    assert abs(bench.sim.plant.state.left_mps) < 1e-3


def test_resumed_frames_after_timeout_do_not_resume_motion(bench):
    bench.arm()
    bench.plc.left = bench.plc.right = 0.5
    bench.run(0.5)
    bench.plc.sending = False
    bench.run(0.3)
    bench.plc.sending = True  # the PLC comes back with the old, non-zero setpoints
    bench.run(0.5)
    assert bench.mode is McuMode.STOCK
    assert bench.sim.left_cmd_mps == 0.0
    assert bench.sim.counters["refused_nonzero"] > 0


@pytest.mark.parametrize(
    "spoil",
    [
        pytest.param(lambda plc: setattr(plc, "freeze_counter", True), id="frozen-counter"),
        pytest.param(lambda plc: setattr(plc, "bad_crc", True), id="bad-crc"),
        pytest.param(lambda plc: setattr(plc, "dlc", 7), id="wrong-dlc"),
    ],
)
def test_e2e_failure_gives_stock(bench, spoil):
    bench.arm()
    bench.plc.left = bench.plc.right = 0.5
    bench.run(0.5)
    spoil(bench.plc)
    t_spoil = bench.t
    bench.run(0.1)
    t_stock = bench.first_status_after(t_spoil, McuMode.STOCK)
    assert t_stock is not None
    n = bench.sim.params.max_e2e_errors
    # The N-th bad frame (one per 10 ms; a frozen counter is first seen in the
    # second frame) drops REMOTE; the next status shows it.
    assert t_stock - t_spoil <= (n + 1) * 0.010 + STATUS_CYCLE_S
    assert bench.sim.left_cmd_mps == 0.0
    errors = sum(v for k, v in bench.sim.counters.items() if k.startswith("drive_wrong"))
    assert errors + bench.sim.counters["drive_repeated"] >= n


def test_single_e2e_error_is_tolerated(bench):
    bench.arm()
    bench.plc.left = bench.plc.right = 0.3
    bench.run(0.2)
    bench.plc.bad_crc = True
    bench.run(0.010)  # exactly one bad frame
    bench.plc.bad_crc = False
    bench.run(0.2)
    assert bench.mode is McuMode.REMOTE
    assert bench.sim.counters["drive_wrong_crc"] == 1


def test_panel_estop_stops_and_blocks_remote(bench):
    bench.arm()
    bench.plc.left = bench.plc.right = 0.5
    bench.run(0.5)
    bench.send_panel(SwitchState.ON)
    t_estop = bench.t
    bench.run(0.1)
    t_stock = bench.first_status_after(t_estop, McuMode.STOCK)
    assert t_stock is not None and t_stock - t_estop <= STATUS_CYCLE_S + 0.001
    sig = bench.status[-1][1]
    assert sig["EStopActive"] == 1 and sig["RemoteReady"] == 0
    assert bench.sim.left_cmd_mps == 0.0
    # While pressed, even a correct zero request is refused.
    bench.plc.left = bench.plc.right = 0.0
    bench.run(0.3)
    assert bench.mode is McuMode.STOCK
    assert bench.sim.counters["refused_estop"] > 0
    # Released (the panel stream synchronised: 16 frames): a fresh zero request
    # hands over again.
    for _ in range(16):
        bench.send_panel(SwitchState.OFF)
        bench.run(0.05)
    assert bench.mode is McuMode.REMOTE and bench.status[-1][1]["EStopActive"] == 0


def test_panel_estop_not_available_counts_as_pressed(bench):
    bench.send_panel(SwitchState.NOT_AVAILABLE)
    bench.run(0.05)
    assert bench.status[-1][1]["EStopActive"] == 1


def test_console_estop_and_fault(bench):
    bench.arm()
    assert bench.sim.control("estop on", bench.t) == "OK estop on"
    bench.run(0.05)
    assert bench.mode is McuMode.STOCK and bench.status[-1][1]["EStopActive"] == 1
    bench.sim.control("estop off", bench.t)
    bench.run(0.1)
    assert bench.mode is McuMode.REMOTE  # the PLC still requests with zeros
    assert bench.sim.control("fault 42", bench.t) == "OK fault 42"
    bench.run(0.2)
    sig = bench.status[-1][1]
    assert sig["McuMode"] == McuMode.FAULT and sig["FaultCode"] == 42 and sig["RemoteReady"] == 0
    assert bench.sim.left_cmd_mps == 0.0
    bench.sim.control("fault 0", bench.t)
    bench.run(0.1)
    assert bench.mode is McuMode.REMOTE and bench.status[-1][1]["FaultCode"] == 0


def test_output_fault_injection(bench):
    bench.sim.control("freeze-counter on", 0.0)
    bench.run(0.1)
    assert E2EStatus.REPEATED in bench.status_e2e
    bench.sim.control("freeze-counter off", bench.t)
    bench.sim.control("bad-crc on", bench.t)
    bench.status_e2e.clear()
    bench.run(0.1)
    assert set(bench.status_e2e) == {E2EStatus.WRONG_CRC}
    bench.sim.control("bad-crc off", bench.t)
    bench.sim.control("wrong-dlc on", bench.t)
    bench.status_e2e.clear()
    bench.run(0.1)
    assert set(bench.status_e2e) == {E2EStatus.WRONG_LENGTH}
    bench.sim.control("wrong-dlc off", bench.t)
    bench.sim.control("silent on", bench.t)
    n = len(bench.received)
    bench.run(0.2)
    assert len(bench.received) == n
    bench.sim.control("silent off", bench.t)
    bench.run(0.1)
    assert len(bench.received) > n


def test_bad_console_lines_are_refused(bench):
    for line in ("", "silent maybe", "fault x", "fault 300", "launch"):
        with pytest.raises(ValueError):
            bench.sim.control(line, 0.0)


def test_encoders_and_imu_follow_the_plant(bench):
    bench.arm()
    bench.plc.left, bench.plc.right = 0.3, 0.5
    bench.run(3.0)
    enc = DB.get_message_by_name("MCU_Encoders")
    imu = DB.get_message_by_name("IMU_Motion")
    last = {}
    for _, msg in bench.received:
        last[msg.arbitration_id] = msg
    e = enc.decode(last[enc.frame_id].data)
    r = bench.sim.plant.params.sprocket_radius_m
    assert e["LeftSprocketSpeed"] == pytest.approx(0.3 / r, abs=0.01)
    left_count, _ = bench.sim.plant.encoder_counts()
    assert e["LeftEncoderCount"] == pytest.approx(left_count & 0xFFFF, abs=60)
    i = imu.decode(last[imu.frame_id].data)
    assert i["YawRate"] == pytest.approx(0.2 / 3.3, abs=0.003)


@pytest.mark.bench
def test_across_processes_handoff_then_plc_silence(tmp_path):
    """`turner hub` + `turner mcu-sim` as processes; this test is the PLC."""
    truth = tmp_path / "truth.csv"
    with ProcessGroup() as group:
        hub, channel = start_hub(tmp_path / "hub.log", can_log_path=tmp_path / "can.log")
        group.add(hub)
        mcu = group.spawn(
            ["mcu-sim", "--can-interface", "remote", "--can-channel", channel]
            + ["--truth-log", str(truth)],
            tmp_path / "mcu.log",
            name="mcu-sim",
        )
        mcu.wait_for_line(r"^READY", 15.0)
        bus = can.Bus(interface="remote", channel=channel)
        try:
            plc = FakePlc()
            plc.request = True
            rx = E2EReceiver(**STATUS_E2E, sync_counter=1)

            def mode_seen(want: McuMode, until_s: float) -> float | None:
                while time.monotonic() < until_s:
                    msg = bus.recv(0.005)
                    if msg is not None and msg.arbitration_id == STATUS.frame_id:
                        ok = rx.check(bytes(msg.data)) in ACCEPTED
                        sig = STATUS.decode(msg.data, decode_choices=False)
                        if ok and sig["McuMode"] == want:
                            return time.monotonic()
                return None

            # Handoff: zero-setpoint requests every 10 ms until REMOTE.
            deadline = time.monotonic() + 5.0
            remote_at = None
            while remote_at is None and time.monotonic() < deadline:
                bus.send(plc.frame())
                remote_at = mode_seen(McuMode.REMOTE, time.monotonic() + 0.01)
            assert remote_at is not None, mcu.tail()
            mcu.wait_for_line(r"^MODE REMOTE", 2.0)
            plc.left = plc.right = 0.4
            end = time.monotonic() + 0.5
            while time.monotonic() < end:
                bus.send(plc.frame())
                last_sent = time.monotonic()
                time.sleep(0.01)
            # The PLC falls silent: the MCU must go back to stock by itself.
            stock_at = mode_seen(McuMode.STOCK, last_sent + 2.0)
            assert stock_at is not None, mcu.tail()
            reaction_s = stock_at - last_sent
            print(
                f"\nacross processes: PLC silent -> MCU_Status STOCK after "
                f"{reaction_s * 1000:.1f} ms (wall clock, timeout 100 ms)"
            )
            assert reaction_s < 2.0
            mcu.wait_for_line(r"^MODE STOCK \(PLC frames timed out\)", 2.0)
            mcu.send("estop on")
            mcu.wait_for_line(r"^OK estop on", 2.0)
            time.sleep(0.6)  # let the truth log flush
        finally:
            bus.shutdown()
        procs = list(group.processes)
    for proc in procs:
        assert not proc.running and not proc.group_alive(), proc
    rows = list(csv.DictReader(truth.open()))
    assert {"STOCK", "REMOTE"} <= {r["mcu_mode"] for r in rows}
    assert max(float(r["x_m"]) for r in rows) > 0.05  # it moved while REMOTE
    assert float(rows[-1]["left_cmd_mps"]) == 0.0
    # The hub's candump log holds the PLC's frames and decodes with the DBC.
    frames = list(can.CanutilsLogReader(tmp_path / "can.log"))
    ids = {m.arbitration_id for m in frames}
    assert {DRIVE.frame_id, STATUS.frame_id} <= ids
    decoded = [DB.decode_message(m.arbitration_id, m.data) for m in frames[:50]]
    assert all(isinstance(d, dict) for d in decoded)


def test_invalid_config_stops_mcu_sim_naming_the_key(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[machine]\ntrack_gauge_m = -1.0\n")
    with ProcessGroup() as group:
        proc = group.spawn(["mcu-sim", "--config", str(bad)], tmp_path / "mcu.log")
        rc = proc.popen.wait(20)
    assert rc == 2
    assert "machine.track_gauge_m" in (tmp_path / "mcu.log").read_text()


def test_dbc_is_the_real_contract():
    assert isinstance(DB, cantools.database.can.Database)
    assert DRIVE.frame_id == 0x100 and STATUS.length == 8


def _alive(pid: int) -> bool:
    """A process that exists and is not a zombie."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


@pytest.mark.bench
def test_process_group_leaves_no_orphan_on_exception(tmp_path):
    with pytest.raises(RuntimeError), ProcessGroup() as group:
        hub, _ = start_hub(tmp_path / "hub.log")
        group.add(hub)
        raise RuntimeError("the bench crashed")
    assert not hub.running and not hub.group_alive()


@pytest.mark.bench
def test_children_die_with_a_killed_parent(tmp_path):
    """A SIGKILLed bench runner (no cleanup code runs) still leaves no hub behind."""
    import signal
    import subprocess
    import sys

    script = (
        "import sys, time\n"
        "from bench.procs import start_hub\n"
        f"hub, ch = start_hub({str(tmp_path / 'hub.log')!r})\n"
        "print(hub.pid, flush=True)\n"
        "time.sleep(60)\n"
    )
    parent = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        hub_pid = int(parent.stdout.readline())
        assert _alive(hub_pid)
        parent.send_signal(signal.SIGKILL)
        parent.wait(5)
        deadline = time.monotonic() + 5.0
        while _alive(hub_pid) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not _alive(hub_pid)
    finally:
        parent.kill()
        parent.wait(5)
        parent.stdout.close()


def test_other_nodes_frames_are_ignored_and_unknown_ids_counted(bench):
    bench.arm()
    compost = DB.get_message_by_name("Compost_Gas")
    for _ in range(5):
        bench.plc_bus.send(
            can.Message(
                arbitration_id=compost.frame_id, data=bytes(compost.length), is_extended_id=False
            )
        )
        bench.plc_bus.send(can.Message(arbitration_id=0x7FF, data=bytes(8), is_extended_id=False))
        bench.run(0.01)
    assert bench.sim.counters["unknown_ids"] == 5
    assert bench.mode is McuMode.REMOTE


def test_stock_drive_moves_the_stock_machine_and_clears_remote_ready(bench):
    """`stock-drive LEFT RIGHT`: a person on the manufacturer's controls. The
    MCU reports the measured speeds, RemoteReady 0 while driven or moving, and
    refuses a remote request meanwhile."""
    assert bench.sim.control("stock-drive 0.8 0.8", bench.t) == "OK stock-drive 0.8 0.8"
    bench.run(2.0)
    sig = bench.status[-1][1]
    assert sig["McuMode"] == McuMode.STOCK
    assert sig["LeftTrackSpeed"] == pytest.approx(0.8, abs=0.01)
    assert sig["RemoteReady"] == 0
    bench.plc.request, bench.plc.sending = True, True
    bench.run(0.5)
    assert bench.mode is McuMode.STOCK and bench.sim.counters["refused_not_ready"] > 0
    bench.sim.control("stock-drive 0 0", bench.t)
    bench.run(2.0)
    assert bench.status[-1][1]["RemoteReady"] == 1
    assert bench.mode is McuMode.REMOTE  # the request is granted once it stands


def test_stuck_track_keeps_its_speed(bench):
    bench.arm()
    bench.plc.left = bench.plc.right = 0.5
    bench.run(1.5)
    assert bench.sim.control("stuck-track left", bench.t) == "OK stuck-track left"
    bench.plc.left = bench.plc.right = 0.0
    bench.run(1.5)
    sig = bench.status[-1][1]
    assert sig["LeftTrackSpeed"] == pytest.approx(0.5, abs=0.01)  # does not follow
    assert sig["RightTrackSpeed"] == pytest.approx(0.0, abs=0.01)
    bench.plc.sending = False  # even in STOCK after the PLC's silence
    bench.run(0.5)
    assert bench.mode is McuMode.STOCK
    assert bench.status[-1][1]["LeftTrackSpeed"] == pytest.approx(0.5, abs=0.01)
    bench.sim.control("stuck-track off", bench.t)
    bench.run(1.5)
    assert bench.status[-1][1]["LeftTrackSpeed"] == pytest.approx(0.0, abs=0.01)


@pytest.mark.parametrize(
    "line", ["stock-drive", "stock-drive 1", "stock-drive x 0", "stock-drive 5 5", "stuck-track up"]
)
def test_bad_new_console_lines_are_refused(bench, line):
    with pytest.raises(ValueError, match="usage"):
        bench.sim.control(line, 0.0)
