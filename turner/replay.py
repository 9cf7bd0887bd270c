"""`turner replay RUN.mcap --nav|--guard`: a recorded run through the same code again.

``--nav`` feeds the recorded sensors' bytes (NMEA, Xbus, CAN) through navigation's
readers, EKF and follower with the recorded times (nav/replay.py) and writes the
derived channels (pose, transform, fix, commands) to a new MCAP; ``--guard`` does the
same for the protective field from the VLP-32C's packets (guard/replay.py).
``--compare`` prints the differences to the recorded derived channels (identical on
the same code; the regression check of a change) and exits 1 when any differ. A
recording cut off by a crash replays up to its last complete chunk, and says where
it ended. A file that is not a recording, or lacks a needed channel, exits 2 naming
what is missing.

A ROS 2 bag recorded on a ROS machine (standard messages only: NavSatFix, a heading,
Imu, can_msgs/Frame; topic names with ``--ros2-topic /fix=/gnss/fix``) replays too:
its messages become the sensors' bytes again (record/ros2.py) and navigation steps at
its controller's rate; such a bag has no ``nav.setup``, so ``--plan`` (with
``--sensors``, ``--config``, ``--origin`` as for ``turner nav --follow``) names the
files. A missing topic exits 2 naming it.

Examples:
  turner replay runs/circle/record/nav.mcap --nav --compare
  turner replay runs/circle/record/nav.mcap --nav --tracker k_heading_per_s=2.5 --compare
  turner replay runs/guard/record/guard.mcap --guard --out /tmp/guard-replay.mcap
  turner replay bag/ --nav --compare     # a ROS 2 bag (record/ros2.py's topics)
  turner replay ros-bag/ --nav --plan follow.toml --sensors sensors.toml --config site.toml
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("recording", help="an MCAP recording (a node's or merged) or a ROS 2 bag")
    what = parser.add_mutually_exclusive_group(required=True)
    what.add_argument("--nav", action="store_true", help="replay navigation (EKF, follower)")
    what.add_argument("--guard", action="store_true", help="replay the protective field")
    parser.add_argument("--out", metavar="FILE", help="the replay's MCAP (default: beside it)")
    parser.add_argument(
        "--compare", action="store_true", help="print the differences to the recorded channels"
    )
    parser.add_argument(
        "--tracker",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="change a tracker parameter (nav/tracker.py TrackerParams), e.g. k_heading_per_s=2.5",
    )
    parser.add_argument(
        "--ros2-topic",
        action="append",
        default=[],
        metavar="CHANNEL=TOPIC",
        help="a ROS 2 bag's topic for a channel or a standard input (/fix, /heading, "
        "/imu/data, /can/rx; default: record/ros2.py's names)",
    )
    plan = parser.add_argument_group("a bag without nav.setup (recorded on a ROS machine)")
    plan.add_argument("--plan", metavar="FILE", help="the plan followed (as turner nav --follow)")
    plan.add_argument("--sensors", metavar="FILE", help="the sensors TOML (as turner nav)")
    plan.add_argument("--config", metavar="FILE", help="the site configuration TOML")
    plan.add_argument("--origin", metavar="LAT,LON[,H]", help="local ENU origin (as turner nav)")


def _tracker(items: list[str]) -> dict[str, float]:
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep:
            raise ValueError(f"--tracker {item!r}: expected KEY=VALUE")
        out[key.strip()] = float(value)
    return out


def run(args: argparse.Namespace) -> int:
    from record.reader import RecordingError, read_recording

    src = Path(args.recording)
    try:
        tracker = _tracker(args.tracker)
        if src.is_dir():
            from record.ros2 import read_bag

            topics = dict(t.split("=", 1) for t in args.ros2_topic)
            rec = read_bag(src, topics)
        else:
            rec = read_recording(src)
        if rec.standard and args.compare:
            raise ValueError(
                f"--compare: {src} is a bag of standard messages; it holds no derived "
                "channels of this navigation to compare with"
            )
        if not rec.complete:
            print(f"turner replay: {src}: {rec.end}; replaying what is there", file=sys.stderr)
        kind = "nav" if args.nav else "guard"
        stem = src.name.removesuffix(".mcap")
        out = Path(args.out) if args.out else src.parent / f"{stem}-replay-{kind}.mcap"
        if args.nav:
            from nav.replay import DERIVED, compare, format_compare, replay_nav, setup_of

            setup = None
            if args.plan:
                setup = setup_of(
                    args.plan, args.sensors, args.config, None, args.origin, None, None, 2.0
                )
            result = replay_nav(rec, out, tracker, setup)
            print(
                f"replayed {result.steps} control steps to {out}: "
                + ", ".join(f"{t} {n}" for t, n in sorted(result.messages.items()))
                + f"; phase {result.phase}"
                + (f"; {result.short_samples} samples missing" if result.short_samples else "")
            )
            topics = DERIVED
        else:
            from guard.replay import DERIVED, compare, format_compare, replay_guard

            result = replay_guard(rec, out)
            print(f"replayed {result.frames} frames to {out}: {result.summary}")
            topics = DERIVED
        if not rec.complete:
            print(f"the recording ended: {rec.end}")
        if args.compare:
            diffs = compare(rec, read_recording(out), topics)
            print(format_compare(diffs))
            return 0 if all(d.identical for d in diffs) else 1
        return 0
    except (RecordingError, ValueError, TypeError) as err:
        print(f"turner replay: {err}", file=sys.stderr)
        return 2
    except OSError as err:  # a --plan, --sensors or --config file that cannot be read
        print(f"turner replay: {err.filename}: {err.strerror or err}", file=sys.stderr)
        return 2
