"""A generated plant's true windrows as detection would state them (map coordinates).

For runs that need the windrows but not the survey (the HMI's browser test plans
on these); the tests compare detection with the same truth (tests/windrow_truth.py).
"""

from __future__ import annotations

import numpy as np


def windrows_from_truth(plant) -> list:
    """The plant's true windrows as detection's output would state them (map
    coordinates): the route tests plan on these without running detection."""
    from nav.windrows.model import DetectedWindrow
    from nav.windrows.turning import turning_line

    o = np.asarray(plant.origin_xy)
    out = []
    for w in plant.windrows:
        ridge = w.ridge_m(0.5)
        base = w.footprint()
        a, b = w.tips_m()
        tl = turning_line(base, a, b, 3.6)
        z = plant.height_m(ridge[:, 0], ridge[:, 1]) + w.height_m
        out.append(
            DetectedWindrow(
                id=w.id,
                ridge=np.column_stack([ridge + o, z]),
                base_outline=np.asarray(base.exterior.coords) + o,
                turning_line=tl.points + o,
                turning_line_kind=tl.kind,
                coverage=tl.coverage,
                length_m=w.length_m,
                base_width_m=w.base_width_m,
                height_m=w.height_m,
                volume_m3=0.0,
                confidence=1.0,
                points=0,
            )
        )
    return out
