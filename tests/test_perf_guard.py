"""`turner perf guard` (benchmarks/guard.py): frames from the VLP-32C's packets.

A short run: the bench's sensor casts and encodes the frames, two decoders
(sensing/velodyne) and the guard's node time them; every timed frame is a
full frame (the hall: every firing returns), judged, and nothing was dropped.
"""

from __future__ import annotations

import argparse
import json

import pytest

from benchmarks.guard import measure_mode
from siteconf.config import SiteConfig
from turner import perf_guard


def test_the_benchmark_times_full_frames_from_packets():
    out = measure_mode(10, "strongest", SiteConfig())
    assert out["scene"] == "hall" and out["return_mode"] == "strongest"
    assert out["model"] == "VLP-32C" and out["frames"] == 10
    # 57 856 firings a turn at 600 rpm, all but the dropouts and the range limits return.
    assert 55_000 <= out["returns_per_frame"] <= 58_000
    assert 150 <= out["packets_per_frame"] <= 152
    for phase in ("decode_judge", "decode", "judge", "empty"):
        assert out[phase]["n"] == 10 and 0 <= out[phase]["p50_ms"] <= out[phase]["p99_ms"]
    assert out["judge"]["p50_ms"] > 0 and out["decode"]["p50_ms"] > 0
    assert out["decode_judge"]["p50_ms"] > out["judge"]["p50_ms"]
    assert sum(out["verdicts"].values()) == 10 and set(out["verdicts"]) == {"CLEAR"}
    assert out["input"]["dropped"] == 0
    json.dumps(out)


def test_in_dual_return_every_firing_gives_two_returns():
    out = measure_mode(10, "dual", SiteConfig(), hall=True)
    assert out["return_mode"] == "dual"
    assert 110_000 <= out["returns_per_frame"] <= 116_000
    assert 300 <= out["packets_per_frame"] <= 303


def test_the_command_refuses_too_few_frames_and_knows_the_return_modes(capsys):
    parser = argparse.ArgumentParser()
    perf_guard.configure(parser)
    assert perf_guard.run(parser.parse_args(["--frames", "5"])) == 2
    assert "--frames must be >= 10" in capsys.readouterr().err
    args = parser.parse_args(["--return-mode", "dual", "--no-dual", "--json"])
    assert (args.return_mode, args.no_dual, args.json) == ("dual", True, True)
    with pytest.raises(SystemExit):
        parser.parse_args(["--return-mode", "both"])
