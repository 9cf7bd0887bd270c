"""Replay of a recorded drive through navigation (``turner replay RUN.mcap --nav``).

The recording (nav/recording.py) holds the sensors' bytes with their receive times
and every control step's other inputs (``/nav/tick``). Replay builds the follower
from the recorded plan, sensors and site files (``make_follower``, as the process
does), feeds the bytes through the same readers' decoding (the GNSS port's parser,
the Xbus reader, the CAN reader's ``handle``), gives each step the samples of each
kind the live step drained, in the same order (nav/fusion.py ``in_apply_order``),
and runs ``control_step`` with the recorded time and PLC mode. The derived channels
come from the same ``NavRecording.derived``: on the same code a replay is
bit-identical to the recorded drive; on changed code ``compare`` shows how far.

A ROS 2 bag of standard messages (record/ros2.py ``read_bag``: its NavSatFix, heading,
Imu and CAN frames turned back into NMEA, Xbus and frames) has no recorded steps:
replay then steps at the controller's rate on the bag's clock, each step draining
what the readers decoded up to its time (as the live loop drains its inbox), with
the PLC taken as in AUTO and the start requested once the filter is ready (as the
nav process does); the plan and files come from the bag's ``nav.setup`` or
``setup`` (``turner replay --plan``).
"""

from __future__ import annotations

import json
import tempfile
from collections import deque
from dataclasses import dataclass, field, replace
from pathlib import Path

import can

from nav.fusion import CanReader, GnssInput, Inbox, InputCounters, Sample, in_apply_order
from nav.recording import SETUP, NavRecording
from record import channels as ch
from record.compare import ChannelDiff, compare, format_compare  # noqa: F401 - replay's
from record.raw import payload
from record.reader import Message, Recording, RecordingError
from record.writer import Recorder

# What a nav replay needs on every drive (the IMU's bytes: Xbus or the CAN frames).
NEEDED = (ch.NAV_TICK, ch.NAV_NMEA)
# A bag of standard messages: the fix, the tracks' frames (the IMU: see replay_nav).
STANDARD_NEEDED = (ch.NAV_NMEA, ch.NAV_CAN)
STANDARD_PLC_MODE = "AUTO"  # a ROS machine's bag has no PLC: it is taken as in AUTO
# The derived channels replay writes and compares.
DERIVED = (
    ch.NAV_POSE,
    ch.TF,
    ch.NAV_COMMAND,
    ch.NAV_FIX,
    ch.NAV_PLC,
    ch.NAV_ROUTE,
    ch.NAV_WINDROWS,
)


def setup_of(
    plan: str,
    sensors: str | None,
    config: str | None,
    speed_mps: float | None,
    origin: str | None,
    controller: str | None,
    control_rate_hz: float | None,
    settle_s: float,
) -> dict[str, str]:
    """The ``nav.setup`` metadata: the files' texts (a route plan's route file with it)
    and the options, all strings (MCAP metadata)."""
    import tomllib

    out: dict[str, str] = {"plan_name": Path(plan).name, "plan_text": Path(plan).read_text()}
    if not plan.lower().endswith(".csv"):
        spec = tomllib.loads(out["plan_text"]).get("path", {})
        if isinstance(spec, dict) and spec.get("kind") == "route" and "file" in spec:
            route = Path(spec["file"])
            route = route if route.is_absolute() else Path(plan).parent / route
            out["route_name"], out["route_text"] = str(spec["file"]), route.read_text()
            out["offset_xy_m"] = json.dumps(spec.get("offset_xy_m", [0.0, 0.0]))
            windrows = route.parent / "windrows.geojson"  # `turner route plan`'s input
            if windrows.exists():
                out["windrows_text"] = windrows.read_text()
    if sensors:
        out["sensors_text"] = Path(sensors).read_text()
    if config:
        out["config_text"] = Path(config).read_text()
    opts = {
        "speed_mps": speed_mps,
        "origin": origin,
        "controller": controller,
        "control_rate_hz": control_rate_hz,
        "settle_s": settle_s,
    }
    out["options"] = json.dumps(opts)
    return out


def settings_from(setup: dict[str, str], folder: Path, tracker: dict[str, float] | None = None):
    """FollowSettings and the site configuration as the recorded process built them
    (the files written to ``folder``); ``tracker`` changes the tracker's parameters."""
    from nav.follow import FollowSettings
    from nav.follow_plan import load_plan, load_sensor_config, parse_origin
    from nav.tracker import TrackerParams
    from siteconf.config import DEFAULT_ORIGIN, load_site_config

    plan = folder / setup["plan_name"]
    plan.write_text(setup["plan_text"])
    if "route_text" in setup and not Path(setup["route_name"]).is_absolute():
        route = folder / setup["route_name"]
        route.parent.mkdir(parents=True, exist_ok=True)
        route.write_text(setup["route_text"])
    sensors = config = None
    if "sensors_text" in setup:
        sensors = folder / "sensors.toml"
        sensors.write_text(setup["sensors_text"])
    if "config_text" in setup:
        config = folder / "site.toml"
        config.write_text(setup["config_text"])
    opts = json.loads(setup.get("options", "{}"))
    params = TrackerParams()
    if tracker:
        params = replace(params, **tracker)
    settings = FollowSettings(
        plan=load_plan(plan, opts.get("speed_mps")),
        origin=parse_origin(opts["origin"]) if opts.get("origin") else DEFAULT_ORIGIN,
        settle_s=opts.get("settle_s", 2.0),
        quiet=True,
        controller=opts.get("controller"),
        rate_hz=opts.get("control_rate_hz"),
        sensors=load_sensor_config(sensors),
        tracker=params,
    )
    return settings, load_site_config(config)


class ReplayInbox:
    """The decoders' samples by kind, in the order each reader produced them; a step
    takes the recorded number of each kind."""

    def __init__(self) -> None:
        self._by_kind: dict[str, deque[Sample]] = {}
        self.short = 0  # samples a step drained live that the recording does not hold

    def put(self, sample: Sample) -> None:
        self._by_kind.setdefault(type(sample).__name__, deque()).append(sample)

    def take(self, drained: dict[str, int]) -> list[Sample]:
        out: list[Sample] = []
        for kind, n in drained.items():
            q = self._by_kind.get(kind, deque())
            for _ in range(n):
                if not q:
                    self.short += 1
                    break
                out.append(q.popleft())
        return in_apply_order(out)


@dataclass
class ReplayResult:
    steps: int = 0
    messages: dict[str, int] = field(default_factory=dict)
    end: str = ""  # where the recording ended (a cut-off file)
    short_samples: int = 0
    phase: str = ""
    out: str = ""


def replay_nav(
    rec: Recording,
    out: str | Path,
    tracker: dict[str, float] | None = None,
    setup: dict[str, str] | None = None,
) -> ReplayResult:
    """Run the recorded drive through navigation again; the derived channels to ``out``.
    ``setup`` (``setup_of``): the plan and files when the recording has none."""
    from nav.follow import control_step
    from nav.follow_run import make_follower
    from nav.imu_xbus import XbusReader
    from sensing.frames import LocalFrame

    rec.require(STANDARD_NEEDED if rec.standard else NEEDED, "the nav replay")
    setup = rec.metadata.get(SETUP) or setup
    if not setup:
        raise RecordingError(
            f"{rec.path}: no {SETUP} metadata (the plan and files replay needs: "
            "give them with --plan, --sensors, --config)"
        )
    with tempfile.TemporaryDirectory(prefix="turner-replay-") as tmp:
        settings, config = settings_from(setup, Path(tmp), tracker)
    frame = LocalFrame(*settings.origin)
    follower = make_follower(settings, config, frame)
    counters = InputCounters()
    imu_on_can = config.sensors.imu.kind == "can"
    if rec.standard and not imu_on_can:
        rec.require((ch.NAV_XBUS,), "the nav replay with [sensors.imu] kind xbus")
    # Recorded steps take what each drained; paced steps drain as the live loop does.
    inbox: ReplayInbox | Inbox = Inbox() if rec.standard else ReplayInbox()
    reader = CanReader(None, inbox, counters, imu_on_can=imu_on_can)  # type: ignore[arg-type]
    xbus = XbusReader("", config.sensors.imu.baud_rate, inbox, counters)  # type: ignore[arg-type]
    gnss = GnssInput("", config.sensors.gnss.baud_rate, inbox, counters)  # type: ignore[arg-type]
    recorder = Recorder(out, "nav-replay")
    recording = NavRecording(recorder, frame, setup=setup)
    follower.recording = recording
    result = ReplayResult(end=rec.end, out=str(out))

    def feed(m: Message) -> None:
        if m.topic == ch.NAV_NMEA:
            gnss.port.handle(m.message["receive_unix_s"], payload(m.message))
        elif m.topic == ch.NAV_XBUS:
            xbus.feed(payload(m.message), m.message["receive_unix_s"])
        elif m.topic == ch.NAV_CAN:
            reader.handle(_can_message(m), m.message["receive_unix_s"])

    if rec.standard:
        _paced(rec, follower, inbox, feed, settings.control_rate_hz, recording, result)
    for m in () if rec.standard else rec.messages:
        feed(m)
        if m.topic == ch.NAV_TICK:
            t = m.message
            follower.start_requested = bool(t["start_requested"])
            samples = inbox.take(t["drained"])
            control_step(follower, samples, t["now_unix_s"], t["last_unix_s"], t["plc_mode"])
            result.steps += 1
    recorder.close()
    result.messages = dict(recorder.counts)
    result.short_samples = getattr(inbox, "short", 0)
    result.phase = follower.phase
    if recorder.failed:
        raise RecordingError(f"{out}: {recorder.failed}")
    return result


def _paced(rec, follower, inbox, feed, rate_hz: float, recording, result) -> None:
    """A recording without steps (a bag of standard messages): a step every
    1/``rate_hz`` on the bag's clock, draining what was decoded up to its time."""
    from nav.follow import control_step

    if not rec.messages:
        return
    period_ns = round(1e9 / rate_hz)
    t0 = rec.messages[0].log_time_ns
    end = rec.messages[-1].log_time_ns
    i, k, n = 0, 1, len(rec.messages)
    last = t0 / 1e9
    while True:
        now_ns = t0 + k * period_ns
        while i < n and rec.messages[i].log_time_ns <= now_ns:
            feed(rec.messages[i])
            i += 1
        now = now_ns / 1e9
        follower.start_requested = follower.start_requested or follower.fusion.ready
        samples = inbox.drain()
        recording.tick(now, last, STANDARD_PLC_MODE, follower.start_requested, samples)
        control_step(follower, samples, now, last, STANDARD_PLC_MODE)
        result.steps += 1
        last = now
        k += 1
        if now_ns >= end:
            return


def _can_message(m: Message) -> can.Message:
    f = m.message
    return can.Message(
        timestamp=f["bus_timestamp_s"],
        arbitration_id=f["id"],
        data=payload(f),
        is_extended_id=f.get("extended", False),
        is_error_frame=f.get("error", False),
        is_remote_frame=f.get("remote", False),
    )
