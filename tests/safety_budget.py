"""Example counts of the safety properties, scaled from the hypothesis profile.

The ``ci`` profile keeps hypothesis' default of 100 examples, so a weight of
0.3 gives 30 examples in the suite; ``thorough`` sets 3 000, so the same
weight gives 900. ``cap`` bounds the fast unit-level properties, whose ci
weights are large, so a thorough run spends its time on the program-level
ones. Read when the test module is imported, after pytest loaded the profile.
"""

from __future__ import annotations

from hypothesis import settings


def examples(weight: float, cap: int | None = None) -> int:
    """``weight`` times the profile's max_examples, at least one, at most ``cap``."""
    n = max(1, int(settings.default.max_examples * weight))
    return n if cap is None else min(n, cap)
