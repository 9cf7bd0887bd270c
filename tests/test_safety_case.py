"""The safety case is complete and current: every hazard has a test, every
hazard mark names a known hazard, every enforcing reference exists, and the
committed report (docs/safety-report.*) is what `turner safety report`
generates now."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from safety.hazards import BY_ID, HAZARDS
from turner import safety_case
from turner.safety_case import Claim, collect_claims, problems, resolve


def test_every_hazard_has_a_test_and_every_mark_a_known_hazard():
    assert problems(collect_claims()) == []


def test_problems_names_an_unknown_hazard_and_an_unclaimed_one():
    claims = [Claim("tests/x.py::test_a", ("H999",), "")] + [
        Claim(f"tests/x.py::test_{h.id}", (h.id,), "") for h in HAZARDS[1:]
    ]
    found = problems(claims)
    assert "tests/x.py::test_a names unknown hazard H999" in found
    assert any(p.startswith(f"{HAZARDS[0].id} ") and p.endswith("has no test") for p in found)
    assert len(found) == 2


def test_the_scan_finds_marks_on_functions_classes_and_modules(tmp_path):
    (tmp_path / "tests").mkdir()
    (tmp_path / "tests" / "test_x.py").write_text(
        "import pytest\n"
        'pytestmark = [pytest.mark.hazard("H2")]\n'
        '@pytest.mark.hazard("H1", "H3")\n'
        "def test_f():\n"
        '    """Does one thing. And more."""\n'
        '@pytest.mark.hazard("H4")\n'
        "class TestC:\n"
        "    async def test_g(self): ...\n"
        "def helper(): ...\n"
    )
    claims = collect_claims(tmp_path / "tests")
    assert claims == [
        Claim("tests/test_x.py::test_f", ("H2", "H1", "H3"), "Does one thing."),
        Claim("tests/test_x.py::TestC::test_g", ("H2", "H4"), ""),
    ]


def test_a_hazard_id_must_be_a_literal(tmp_path):
    (tmp_path / "test_y.py").write_text(
        "import pytest\nH = 'H1'\n@pytest.mark.hazard(H)\ndef test_f(): ...\n"
    )
    with pytest.raises(ValueError, match="string literals"):
        collect_claims(tmp_path)


@pytest.mark.parametrize("hazard", HAZARDS, ids=lambda h: h.id)
def test_every_enforcing_reference_exists(hazard):
    for reference in hazard.enforced_by:
        assert callable(resolve(reference)), reference


def test_hazard_ids_are_unique_and_numbered():
    assert len(BY_ID) == len(HAZARDS)
    assert [h.id for h in HAZARDS] == [f"H{i}" for i in range(1, len(HAZARDS) + 1)]


def test_committed_report_is_current():
    """docs/safety-report.md and .json are the generated report (run
    `turner safety report --write` after changing a mark or a hazard)."""
    claims = collect_claims()
    assert safety_case.REPORT_MD.read_text() == safety_case.report_markdown(claims)
    assert json.loads(safety_case.REPORT_JSON.read_text()) == safety_case.report_data(claims)


def test_cli_report_json_and_exit_code():
    done = subprocess.run(
        [sys.executable, "-m", "turner", "safety", "report", "--json"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    data = json.loads(done.stdout)
    assert [h["id"] for h in data["hazards"]] == [h.id for h in HAZARDS]
    assert all(h["tests"] for h in data["hazards"]) and data["problems"] == []
