"""How much longer start-up waits should be on this CPU: 1 on real hardware and
under KVM, ``TCG_SCALE`` in the vcan VM under software emulation (bench/vm.py
sets ``TURNER_VM_ACCEL`` in the guest). Start-up waits only: the control
timeouts are configuration."""

from __future__ import annotations

import os

ACCEL_ENV = "TURNER_VM_ACCEL"  # "kvm" | "tcg", set by bench/vm.py in its guest
# Waits under software emulation on a shared host: quiet, navigation starts in
# about 60 s there; with the host's vCPUs 40 % stolen (2026-12-21) in more than 300 s.
TCG_SCALE = 30.0


def startup_scale() -> float:
    return TCG_SCALE if os.environ.get(ACCEL_ENV) == "tcg" else 1.0
