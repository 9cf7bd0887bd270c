"""The layers hold in the imports, not only in the running processes.

Contracts at the bottom, applications at the top. Each package may import
only what its row allows; an import across the line fails here. The rows
name whole packages, or single contract modules where a lower layer owns a
contract that a process beside it must speak (the OPC-UA names, the compost
record, the PKI layout, the bus opener). White-box benchmarks and bench
harnesses that reach into a process on purpose are listed by file, each
with its reason.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("safety", "dbc", "plc", "gateway", "nav", "server", "bench", "turner")

# Contracts owned by gateway/ that the processes beside the PLC speak.
GATEWAY_CONTRACTS = (
    "gateway.opcua_contract",  # namespace, node and method names
    "gateway.compost_record",  # the compost reading, navigation -> PLC -> server
    "gateway.certs",  # the PKI layout every OPC-UA client reads its certificate from
    "gateway.users",  # reading one's own credentials file
    "gateway.can_bus",  # opening a bus from the [can] section, for every node
)
# The site's configuration still lives in plc/config.py (machine, limits, can,
# opcua are read by every process): allowed, by name, until it moves out.
SITE_CONFIG = ("plc.config",)
# The start-up scale under emulation: the VM sets it, every process reads it.
EMULATION = ("plc.emulation",)

ALLOWED: dict[str, tuple[str, ...]] = {
    "safety": (),
    "dbc": (),
    "plc": ("safety", "dbc"),
    "gateway": ("safety", "dbc", "plc"),
    "nav": ("safety", "dbc", *GATEWAY_CONTRACTS, *SITE_CONFIG),
    "server": ("gateway.compost_record",),
    "bench": ("safety", "dbc", "nav", *GATEWAY_CONTRACTS, *SITE_CONFIG, *EMULATION),
    "turner": PACKAGES,  # the applications: wiring of every process
}

# Files that import below their row on purpose.
WHITE_BOX: dict[str, tuple[str, str]] = {
    "bench/perf_scan.py": ("plc", "benchmarks the scan task and the program in-process"),
    "bench/perf_opcua.py": ("plc gateway", "benchmarks the OPC-UA gateway beside a scan task"),
    "bench/perf_can.py": ("plc gateway", "benchmarks the CAN link's codec and E2E"),
    "bench/perf_compost.py": ("plc gateway server", "benchmarks uplink, store and the scan"),
    "bench/compost_season.py": ("server", "a season's readings straight into the store"),
    "bench/socketcan_checks.py": ("plc gateway", "the CAN link's socketcan paths, white-box"),
    "bench/perf_guard.py": ("turner", "times the guard process's detector in-process"),
}


def _imports(path: Path) -> list[tuple[int, str]]:
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.append((node.lineno, node.module))
        elif isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
    return out


def _allowed(module: str, rules: tuple[str, ...]) -> bool:
    return any(module == r or module.startswith(r + ".") for r in rules)


def test_every_import_stays_within_its_layer():
    bad = []
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            rel = str(path.relative_to(ROOT))
            rules = ALLOWED[pkg] + (pkg,)
            extra = tuple(WHITE_BOX.get(rel, ("", ""))[0].split())
            for line, module in _imports(path):
                if module.split(".")[0] not in PACKAGES:
                    continue  # the standard library and third parties
                if not _allowed(module, rules + extra):
                    bad.append(f"{rel}:{line} imports {module} (allowed: {', '.join(rules)})")
    assert not bad, "imports across the layers:\n" + "\n".join(bad)


def test_white_box_files_exist_and_need_their_exception():
    """An exception nobody needs any more is removed, not kept as a loophole."""
    for rel, (packages, _why) in WHITE_BOX.items():
        path = ROOT / rel
        assert path.is_file(), rel
        pkg = rel.split("/")[0]
        used = {m.split(".")[0] for _, m in _imports(path)}
        below = [p for p in packages.split() if p in used]
        assert below, f"{rel} no longer imports {packages}: drop its exception"
        for p in below:
            modules = {m for _, m in _imports(path) if m.split(".")[0] == p}
            assert any(not _allowed(m, ALLOWED[pkg]) for m in modules), (rel, p)
