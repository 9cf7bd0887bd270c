"""Each deployment runs on the dependencies its extra names, and nothing more.

A PLC installed with `pip install turner` (the core) must not need the bench's
plotting or the windrow stack; `turner[nav]` must not need the plant server.
Each check imports the deployment's modules in a fresh interpreter where every
third-party package the project declares, but the deployment does not, fails
to import: a module that reaches for one at import time fails here.
"""

from __future__ import annotations

import re
import subprocess
import sys
import tomllib
from importlib.metadata import packages_distributions
from pathlib import Path

import pytest
from packaging.requirements import Requirement

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]


def _name(requirement: str) -> str | None:
    """The distribution's name, or None where its marker excludes this platform."""
    req = Requirement(requirement)
    if req.marker is not None and not req.marker.evaluate({"extra": ""}):
        return None
    return req.name.lower().replace("_", "-")


def _requirements(extras: tuple[str, ...]) -> set[str]:
    """Distribution names of the core plus these extras (self-references resolved)."""
    names = {_name(r) for r in PYPROJECT["dependencies"]}
    todo, seen = list(extras), set()
    while todo:
        extra = todo.pop()
        if extra in seen:
            continue
        seen.add(extra)
        for req in PYPROJECT["optional-dependencies"][extra]:
            m = re.fullmatch(r"turner\[([a-z,]+)\]", req)
            if m:
                todo += m.group(1).split(",")
            else:
                names.add(_name(req))
    return names - {None}


def _import_names(distributions: set[str]) -> set[str]:
    by_dist: dict[str, set[str]] = {}
    for module, dists in packages_distributions().items():
        for d in dists:
            by_dist.setdefault(d.lower().replace("_", "-"), set()).add(module)
    return {m for d in distributions for m in by_dist.get(d, ())}


def _modules(*globs: str) -> list[str]:
    out = []
    for g in globs:
        for p in sorted(ROOT.glob(g)):
            rel = p.relative_to(ROOT).with_suffix("")
            parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
            out.append(".".join(parts))
    return out


DEPLOYMENTS = {
    # extra(s) -> the modules that deployment runs
    (): _modules("plc/*.py", "gateway/*.py", "safety/*.py", "dbc/__init__.py") + ["turner.cli"],
    ("nav",): [
        m
        for m in _modules(
            "nav/*.py",
            "nav/route/*.py",
            "dbc/compost_probe.py",
            "sensing/frames.py",  # the contracts navigation reads its sensors by
            "sensing/nmea.py",
            "sensing/sensor_specs.py",
        )
        if m != "nav.route.plot"  # the route's figure: with the windrow stack's plotting
    ]
    + ["turner.route"],
    ("windrows",): _modules(
        "nav/windrows/*.py",
        "nav/route/plot.py",
        "sensing/cloud_io.py",  # the contracts of the mapping drive's files
        "sensing/lidar_mount.py",
        "sensing/tum.py",
        "sensing/windrow_ids.py",
    )
    + ["turner.windrows"],
    ("server",): _modules("server/*.py") + ["turner.server"],
}

CHECK = """
import importlib, sys
blocked = set(sys.argv[1].split(",")) - {""}
class Block:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in blocked:
            raise ImportError(f"{name} is not a dependency of this deployment")
sys.meta_path.insert(0, Block())
for mod in sys.argv[2].split(","):
    importlib.import_module(mod)
"""


@pytest.mark.parametrize("extras", list(DEPLOYMENTS), ids=lambda e: "+".join(e) or "core")
def test_deployment_imports_only_its_own_dependencies(extras):
    # The test tools are nobody's deployment (and some are others' dependencies).
    everything = _requirements(("all",))
    allowed = _requirements(extras)
    blocked = _import_names(everything - allowed) - _import_names(allowed)
    assert blocked, "no distribution of another extra found installed"
    modules = DEPLOYMENTS[extras]
    proc = subprocess.run(
        [sys.executable, "-c", CHECK, ",".join(sorted(blocked)), ",".join(modules)],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=240,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]


def test_every_extra_and_no_unused_dependency():
    """`all` holds every extra; every declared distribution is imported somewhere."""
    extras = PYPROJECT["optional-dependencies"]
    assert _requirements(("all",)) == _requirements(tuple(e for e in extras if e != "test"))
    sources = "\n".join(
        p.read_text()
        for pkg in (
            "plc",
            "gateway",
            "safety",
            "dbc",
            "sensing",
            "record",
            "nav",
            "sim",
            "guard",
            "bench",
            "benchmarks",
            "server",
            "turner",
        )
        for p in (ROOT / pkg).rglob("*.py")
    )
    imported = set(re.findall(r"^\s*(?:from|import) ([A-Za-z_]\w*)", sources, re.M))
    for dist in _requirements(("all",)):
        names = _import_names({dist})
        assert names & imported, f"{dist} is declared but nothing imports it"
