"""`turner vm run [--writable DIR] -- CMD...`: run CMD in a small VM whose kernel has vcan.

Why: this machine kind's kernel has no CAN (no AF_CAN, no vcan module), so the
bench's SocketCAN paths (kernel receive filters, error frames, ENOBUFS on a
full transmit queue, kernel timestamps) cannot run on it. Debian's own kernel
can: the VM boots it under qemu with a tiny busybox initramfs, mounts the
host's root read-only over 9p, chroots into it (so the checkout, its .venv
and can-utils are the host's own), brings up ``lo`` and ``vcan0``, runs CMD
in the same working directory and powers off. CMD's stdout and stderr come
back as they are written, its exit status is ``turner vm run``'s.

``--writable DIR`` shares DIR read-write at the same path (a second 9p share);
everything else is read-only, ``/tmp`` is a tmpfs of the guest. The checkout
this `turner` runs from, the working directory and the Python environment are
shares of their own, read-only at their paths over the guest's tmpfs, so a
checkout under the host's /tmp (a fresh clone) is there too
(``bench.vm.read_only_shares``).

The kernel and the initramfs are built once into the cache folder
(``$TURNER_VM_CACHE``, default ``~/.cache/turner/vm``) by ``turner vm build``
or on first use: ``apt-get download`` of the
package ``linux-image-amd64`` depends on, ``dpkg-deb -x``, the modules in
``modprobe --show-depends`` order, busybox-static. KVM is tried first with a
short boot timeout, except where /dev/kvm is PVM (``kvm_pvm``: these machines'
nested virtualisation, which runs only PVM-enabled guest kernels; Debian's
hangs right after "Probing EDD"); if the guest does not report its boot in
time, it runs under TCG
(software emulation, several times slower: the guest sees
``TURNER_VM_ACCEL=tcg`` and the bench scales its start-up timeouts,
``bench.vm.time_scale``).

Examples:
  turner vm status
  turner vm run -- ip -details link show vcan0
  turner vm run --writable runs -- turner bench faults --can-interface socketcan
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from bench import vm


def configure(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    b = sub.add_parser("build", help="fetch the kernel and build the initramfs (once)")
    b.add_argument("--force", action="store_true", help="rebuild even if cached")
    r = sub.add_parser("run", help="run CMD in the VM with vcan0 up: turner vm run -- CMD...")
    r.add_argument("--writable", type=Path, metavar="DIR", help="share DIR read-write")
    r.add_argument(
        "--accel", choices=("auto", "kvm", "tcg"), default="auto", help="default: KVM, else TCG"
    )
    r.add_argument("--timeout-s", type=float, help="stop the VM after this long")
    r.add_argument("cmd", nargs=argparse.REMAINDER, help="the command (after --)")
    sub.add_parser("status", help="print what is cached and whether the VM can run here")
    c = sub.add_parser(
        "checks",
        help="in the VM (or on a Linux with vcan0, as root): the CAN link's SocketCAN-only "
        "paths, as JSON (bench/socketcan_checks.py); exit 1 if one fails",
    )
    c.add_argument("--out", type=Path, help="write the JSON here too")
    c.add_argument("--channel", default="vcan0", help="the SocketCAN interface")


def run(args: argparse.Namespace) -> int:
    try:
        if args.action == "build":
            vm.build(force=args.force)
            return 0
        if args.action == "checks":
            from bench.socketcan_checks import run_checks

            results = run_checks(args.channel)
            text = json.dumps(results, indent=2)
            print(text)
            if args.out:
                args.out.write_text(text + "\n")
            return 0 if results["passed"] else 1
        if args.action == "status":
            cache = vm.cache_dir()
            meta = (cache / "kernel.json").read_text() if vm.built(cache) else "{}"
            print(
                json.dumps(
                    {
                        "cache": str(cache),
                        "built": vm.built(cache),
                        "unavailable": vm.available(),
                        "kernel": json.loads(meta),
                    },
                    indent=2,
                )
            )
            return 0
        cmd = args.cmd[1:] if args.cmd[:1] == ["--"] else args.cmd
        if not cmd:
            print("turner vm run: no command (turner vm run -- CMD...)", file=sys.stderr)
            return 2
        return vm.run_in_vm(cmd, writable=args.writable, accel=args.accel, timeout_s=args.timeout_s)
    except vm.VmError as err:
        print(f"turner vm: {err}", file=sys.stderr)
        return 125
