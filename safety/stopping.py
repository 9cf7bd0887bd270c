"""The stopping distance the protective field must cover, in one place.

The guard sizes its field with it and the PLC checks the guard's reported
field length against it, so both must compute the same number: pure,
numpy-free (the PLC installs no numpy).
"""

from __future__ import annotations

import math


def protective_length_m(
    speed_mps: float,
    reaction_time_s: float,
    decel_mps2: float,
    margin_m: float,
    min_length_m: float,
) -> float:
    """v * t_react + v^2 / (2 a_stop) + margin, at least ``min_length_m``.

    A speed that is no number counts as standing (the guard refuses such a
    speed on its own: a FAULT verdict)."""
    v = abs(speed_mps) if math.isfinite(speed_mps) else 0.0
    return max(min_length_m, v * reaction_time_s + v * v / (2.0 * decel_mps2) + margin_m)
