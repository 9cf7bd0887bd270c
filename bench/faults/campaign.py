"""The fault campaign: every row of bench/faults/table.py on its own stack, one table."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

from bench.faults.gnss import GNSS_ROWS
from bench.faults.rows import config_invalid_row
from bench.faults.run import run_fault
from bench.faults.table import FAULTS
from bench.observe import TOLERANT_STACK
from bench.vm import time_scale


def _broken_row(name: str, expected: str, err: Exception) -> dict:
    """A run that broke is a failed row, not a broken campaign."""
    return {
        "fault": name,
        "expected": expected,
        "reaction_s": None,
        "peak_track_speed_after_mps": None,
        "passed": False,
        "detail": {"error": f"{type(err).__name__}: {err}"},
    }


def run_campaign(args: Any) -> int:
    if args.list:
        for f in FAULTS:
            print(f"{f.name:26s} {f.expected}")
        for name, (expected, _) in GNSS_ROWS.items():
            print(f"{name:26s} {expected}")
        print(f"{'config_invalid':26s} start-up refused, the message names the key")
        return 0
    out = Path(args.out or Path("runs") / time.strftime("faults-%Y%m%d-%H%M%S"))
    out.mkdir(parents=True, exist_ok=True)
    interface = getattr(args, "can_interface", None)
    stack_kw: dict[str, Any] = {}
    if interface:
        # An existing bus (vcan0): its own rows by default; the hub's rows inject
        # through the hub and are chosen only by name (--only).
        stack_kw["can_bus"] = (interface, args.can_channel)
        chosen = [f for f in FAULTS if f.bus == interface]
    else:
        chosen = [f for f in FAULTS if f.bus is None]
    if getattr(args, "pki_dir", None):
        stack_kw["pki_dir"] = args.pki_dir
    if time_scale() > 1.0:
        # Under an emulated CPU (bench/vm.py, TCG) the production link timeouts
        # trip on the emulation's stalls: the pause-tolerant ones of the bench.
        stack_kw.update(TOLERANT_STACK)
    if args.only:
        names = set(args.only.split(","))
        chosen = [f for f in FAULTS if f.name in names]
    rows = []
    with_config_row = (not args.only and not interface) or "config_invalid" in (args.only or "")
    # The receiver's rows run their own jobs (navigation following on the simulated
    # receiver): in the whole campaign on the hub, or by name.
    only = set((args.only or "").split(","))
    gnss_rows = [n for n in GNSS_ROWS if (not args.only and not interface) or n in only]
    total = len(chosen) + len(gnss_rows) + int(with_config_row)
    for i, fault in enumerate(chosen, 1):
        print(f"[{i:2d}/{total}] {fault.name} ...", flush=True)
        try:
            row = run_fault(fault, out, stack_kw)
        except Exception as err:  # a broken run is a failed row, not a broken campaign
            row = _broken_row(fault.name, fault.expected, err)
        rows.append(row)
        _print_row(row)
        (out / "faults.json").write_text(json.dumps(rows, indent=2) + "\n")  # so far
    for name in gnss_rows:
        print(f"[{len(rows) + 1:2d}/{total}] {name} ...", flush=True)
        try:
            row = GNSS_ROWS[name][1](out)
        except Exception as err:  # a broken run is a failed row, not a broken campaign
            row = _broken_row(name, GNSS_ROWS[name][0], err)
        rows.append(row)
        _print_row(row)
        (out / "faults.json").write_text(json.dumps(rows, indent=2) + "\n")
    if with_config_row:
        print(f"[{total:2d}/{total}] config_invalid ...", flush=True)
        rows.append(config_invalid_row(out / "config_invalid"))
        _print_row(rows[-1])
    (out / "faults.json").write_text(json.dumps(rows, indent=2) + "\n")
    print()
    print(format_table(rows))
    print(f"\n{sum(r['passed'] for r in rows)}/{len(rows)} passed; faults.json in {out.resolve()}")
    return 0 if all(r["passed"] for r in rows) else 1


def _print_row(row: dict[str, Any]) -> None:
    rs = row["reaction_s"]
    rs = "-" if rs is None else f"{rs * 1e3:.0f} ms"
    print(
        f"      {'PASS' if row['passed'] else 'FAIL'}  reaction {rs}  "
        f"peak after {row['peak_track_speed_after_mps']}  {row['detail']}",
        flush=True,
    )


def format_table(rows: list[dict[str, Any]]) -> str:
    head = f"| {'fault':26s} | {'reaction':>9s} | {'peak after':>10s} | passed | expected"
    lines = [head, "|" + "-" * 28 + "|" + "-" * 11 + "|" + "-" * 12 + "|--------|---------"]
    for r in rows:
        rs = "-" if r["reaction_s"] is None else f"{r['reaction_s'] * 1e3:.0f} ms"
        peak = r["peak_track_speed_after_mps"]
        peak = "-" if peak is None else f"{peak:.3f} m/s"
        lines.append(
            f"| {r['fault']:26s} | {rs:>9s} | {peak:>10s} | "
            f"{'yes' if r['passed'] else 'NO':6s} | {r['expected']}"
        )
    return "\n".join(lines)
