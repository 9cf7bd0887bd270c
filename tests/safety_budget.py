"""Example counts of the safety properties, scaled from the hypothesis profile.

The ``ci`` profile keeps hypothesis' default of 100 examples, so a weight of
0.3 gives 30 examples in the suite; ``thorough`` sets 20 000, so the same
weight gives 6 000. Read when the test module is imported, after pytest has
loaded the profile.
"""

from __future__ import annotations

from hypothesis import settings


def examples(weight: float) -> int:
    """``weight`` times the profile's max_examples, at least one."""
    return max(1, int(settings.default.max_examples * weight))
