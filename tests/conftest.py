"""Suite-wide settings: hypothesis profiles and the hazard marks.

Profiles: ``ci`` (the default; derandomized, so every run draws the same
examples and a failure reproduces) and ``thorough`` (the same properties with
many more examples: ``turner safety prove`` or ``pytest
--hypothesis-profile thorough -m safety``). Safety properties scale their
example counts from the profile (tests/safety_budget.py).
"""

from __future__ import annotations

import os

import pytest
from hypothesis import Phase, settings

from safety.hazards import BY_ID

settings.register_profile("ci", derandomize=True, database=None, print_blob=True)
# No deadline: an example's time on a loaded VM that pauses its vCPUs is not the property.
settings.register_profile("thorough", max_examples=3_000, deadline=None, print_blob=True)
# Mutation runs only need to know whether a mutant is killed: no shrinking.
settings.register_profile(
    "mutation",
    derandomize=True,
    database=None,
    phases=[Phase.explicit, Phase.generate],
    max_examples=20,
    deadline=None,
)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """A test that claims an unknown hazard stops the run, naming it."""
    for item in items:
        for mark in item.iter_markers("hazard"):
            unknown = [hid for hid in mark.args if hid not in BY_ID]
            if unknown or not mark.args:
                raise pytest.UsageError(
                    f"{item.nodeid}: hazard mark names unknown hazard(s) {unknown or '(none)'}"
                )
