"""`turner record JOB`: recordings (MCAP, record/) as files.

  turner record summary RUN.mcap [--json]   channels, schemas, counts, size per minute
  turner record merge OUT.mcap A.mcap B.mcap  the nodes' files as one, on the common clock
  turner record cut RUN.mcap OUT.mcap --seconds 20   the first seconds as a complete file
  turner record plot RUN.mcap OUT.png          one figure: path, track speeds, modes
  turner record export RUN.mcap --ros2 OUT   a ROS 2 bag of standard messages (rosbags)

A file that is not a recording exits 2 naming it; a file cut off by a crash is
read up to its last complete chunk and the summary says where it ended.
"""

from __future__ import annotations

import argparse
import json
import sys


def configure(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="job", required=True)
    s = sub.add_parser("summary", help="channels, schemas, message counts, size per minute")
    s.add_argument("recording")
    s.add_argument("--json", action="store_true", help="print JSON")
    m = sub.add_parser("merge", help="join the nodes' files into one on the common clock")
    m.add_argument("out")
    m.add_argument("inputs", nargs="+")
    m.add_argument(
        "--offset",
        action="append",
        default=[],
        metavar="NODE=SECONDS",
        help="a node's clock minus the common clock (NODE: the file's stem, e.g. guard)",
    )
    c = sub.add_parser("cut", help="the first seconds of a recording as a complete file")
    c.add_argument("recording")
    c.add_argument("out")
    c.add_argument("--seconds", type=float, required=True)
    pl = sub.add_parser("plot", help="one PNG from the recording: path, track speeds, modes")
    pl.add_argument("recording")
    pl.add_argument("out")
    e = sub.add_parser("export", help="a ROS 2 bag of standard messages (rosbags)")
    e.add_argument("recording")
    e.add_argument("--ros2", required=True, metavar="DIR", help="the bag's folder (new)")


def run(args: argparse.Namespace) -> int:
    from record import files
    from record.reader import RecordingError, read_recording

    try:
        if args.job == "summary":
            info = files.summary(read_recording(args.recording))
            if args.json:
                print(json.dumps(info, indent=2))
            else:
                print(
                    f"{info['file']}: {info['messages']} messages in {info['duration_s']} s, "
                    f"{info['bytes'] / 1e6:.2f} MB ({info['mb_per_minute']} MB/min), "
                    f"{info['end']}"
                )
                for topic, c in info["channels"].items():
                    print(f"  {topic:24} {c['schema']:24} {c['messages']:8} {c['rate_hz']} Hz")
        elif args.job == "merge":
            offsets = {k: float(v) for k, v in (o.split("=", 1) for o in args.offset)}
            w = files.merge(args.inputs, args.out, offsets)
            if w.failed:
                print(f"turner record: merge failed: {w.failed}", file=sys.stderr)
                return 1
            print(f"merged {len(args.inputs)} files to {args.out}: {sum(w.counts.values())} msgs")
        elif args.job == "cut":
            w = files.cut(args.recording, args.out, args.seconds)
            if w.failed:
                print(f"turner record: cut failed: {w.failed}", file=sys.stderr)
                return 1
            print(f"cut {args.seconds:g} s to {args.out}: {sum(w.counts.values())} messages")
        elif args.job == "plot":
            from bench.analysis.recording_plot import plot_recording

            print(f"plot: {plot_recording(read_recording(args.recording), args.out)}")
        elif args.job == "export":
            from record.ros2 import export_ros2

            counts = export_ros2(read_recording(args.recording), args.ros2)
            print(f"wrote {args.ros2}: " + ", ".join(f"{t} {n}" for t, n in counts.items()))
        return 0
    except (RecordingError, ValueError) as err:
        print(f"turner record: {err}", file=sys.stderr)
        return 2
