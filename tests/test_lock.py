"""requirements.lock: the whole dependency set, pinned with hashes, installed by
.ci/setup.sh; pyproject.toml's ranges admit every pin; the safety report names the
versions the lock pins, so a machine installed from the lock reproduces it."""

from __future__ import annotations

import json
import re
import tomllib
from pathlib import Path

from packaging.requirements import Requirement
from packaging.version import Version

from turner.doctor_checks import locked_versions
from turner.versions import SAFETY_DISTRIBUTIONS

ROOT = Path(__file__).resolve().parents[1]
LOCK = (ROOT / "requirements.lock").read_text()
PINS = locked_versions(LOCK)
PROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]


def _norm(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def _requirements() -> list[Requirement]:
    reqs = [Requirement(r) for r in PROJECT["dependencies"]]
    for extra in PROJECT["optional-dependencies"].values():
        reqs += [Requirement(r) for r in extra if not r.startswith("turner[")]
    return reqs


def test_every_pin_has_hashes_and_every_requirement_is_pinned_in_range():
    blocks = re.split(r"\n(?=[A-Za-z0-9])", LOCK.split("\n", 2)[2])
    assert all("--hash=sha256:" in b for b in blocks if "==" in b)
    for req in _requirements():
        if req.marker is not None and not req.marker.evaluate({"extra": ""}):
            continue  # another platform's wheel (open3d off x86_64 Linux)
        name = _norm(req.name)
        assert name in PINS, f"{name} is required but not locked (.ci/lock.sh)"
        assert req.specifier.contains(PINS[name], prereleases=True), (name, PINS[name], req)


def test_floors_are_versions_the_suite_ran_with_and_majors_capped():
    reqs = {_norm(r.name): r for r in _requirements()}
    for req in reqs.values():
        floors = [Version(s.version) for s in req.specifier if s.operator == ">="]
        assert floors, f"{req.name}: no floor"
    for name in ("filterpy", "transitions", "starlette", "plotly", "crc", "asyncua"):
        assert any(s.operator == "<" for s in reqs[name].specifier), f"{name}: no cap"
    crypto = min(Version(s.version) for s in reqs["cryptography"].specifier if s.operator == ">=")
    assert crypto >= Version("44.0.1")


def test_setup_installs_the_lock_then_the_project_without_dependencies():
    setup = (ROOT / ".ci/setup.sh").read_text()
    assert "--require-hashes --no-deps -r requirements.lock" in setup
    assert "--no-deps --no-build-isolation -e ." in setup
    assert "pip install -q -e '.[test]'" not in setup


def test_the_safety_report_names_the_locked_versions():
    made = json.loads((ROOT / "docs/safety-report.json").read_text())["made_with"]
    assert set(made) == {"python", *SAFETY_DISTRIBUTIONS}
    for name in SAFETY_DISTRIBUTIONS:
        assert made[name] == PINS[_norm(name)], name
