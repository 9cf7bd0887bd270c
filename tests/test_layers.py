"""The layers hold in the imports, not only in the running processes.

Contracts at the bottom, applications at the top. Each package may import
only what its row allows; an import across the line fails here. The rows
name whole packages, or single contract modules where a lower layer owns a
contract that a process beside it must speak (the OPC-UA names, the compost
record, the PKI layout, the bus opener, a bench node's console). White-box
benchmarks and bench harnesses that reach into a process on purpose are
listed by file, each with its reason. No module takes part in an import
circle, inside a package or across packages.

The table, bottom to top (a row may import the rows it names):

    contracts   safety, dbc, siteconf, sensing (frames, sensor formats and figures),
                record (the recorded channels, their schemas, the MCAP writer and reader)
    processes   plc; gateway (+ plc); nav and guard (the nodes: the contracts,
                gateway's contract modules, plc.emulation); server (the compost record,
                websec); hmi (a node, and websec: the sign-in pieces it shares with server)
    the world   sim: the simulated machine, on the contracts only (as nav and guard)
    the bench   bench: the contracts, sim and nav
    the top     benchmarks (the bench's row and bench; white-box files below)
                and turner (everything: the applications wire the processes)
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = (
    "safety",
    "dbc",
    "siteconf",
    "sensing",
    "record",
    "plc",
    "gateway",
    "nav",
    "guard",
    "server",
    "websec",
    "hmi",
    "sim",
    "bench",
    "benchmarks",
    "turner",
)

# Contracts owned by gateway/ that the processes beside the PLC speak.
GATEWAY_CONTRACTS = (
    "gateway.opcua_contract",  # namespace, node and method names
    "gateway.compost_record",  # the compost reading, navigation -> PLC -> server
    "gateway.job_report",  # the night's job report, turner -> PLC uplink -> server
    "gateway.certs",  # the PKI layout every OPC-UA client reads its certificate from
    "gateway.users",  # reading one's own credentials file
    "gateway.can_bus",  # opening a bus from the [can] section, for every node
    "gateway.node_io",  # a bench node's bus from its flags and its stdin console
)
# The start-up scale under emulation: the VM sets it, every process reads it.
EMULATION = ("plc.emulation",)
# What a node beside the PLC may import: the contracts, never another process.
NODE = ("safety", "dbc", "siteconf", "sensing", "record", *GATEWAY_CONTRACTS, *EMULATION)
BENCH = (*NODE, "sim", "nav")

ALLOWED: dict[str, tuple[str, ...]] = {
    "safety": (),
    "dbc": (),
    "siteconf": ("safety", "dbc"),  # the sections every process shares
    "sensing": (),  # frames, sensor formats and figures: below the world and navigation
    # the recorded channels and files: every node may record (the DBC for the bus's
    # channels, the Xbus decoder for a bag's Imu)
    "record": ("sensing", "dbc"),
    "plc": ("safety", "dbc", "siteconf"),
    "gateway": ("safety", "dbc", "siteconf", "plc", "record"),
    "nav": NODE,
    "guard": NODE,  # the protective field's process: a node like navigation
    "server": ("gateway.compost_record", "gateway.job_report", "websec"),
    # the web sign-in pieces the plant server and the HMI share (sessions, CSRF, limiter)
    "websec": (),
    # the operator's HMI: a node beside the PLC (OPC-UA client), a web server like server/
    "hmi": (*NODE, "websec"),
    # The simulated machine: the contracts only, never a process it stands in for or beside.
    "sim": NODE,
    "bench": BENCH,  # the hardware-in-loop bench: runs the processes, imports the world
    "benchmarks": (*BENCH, "bench"),  # beside turner; white-box ones in WHITE_BOX
    "turner": PACKAGES,  # the applications: wiring of every process
}

# Bench files that judge the PLC against its own configuration (watchdog,
# supervision, E2E, handoff timeouts: PLC-only sections), by file.
PLC_CONFIG_READERS: dict[str, str] = {
    "bench/faults/vocabulary.py": "each fault row's deadline is the PLC's configured timeout",
    "bench/analysis/metrics.py": "the handoff deadline and standstill are the PLC's",
    "bench/scenario.py": "a scenario's PLC configuration is checked before the PLC starts",
}

# Files that import below their row on purpose.
WHITE_BOX: dict[str, tuple[str, str]] = {
    "benchmarks/scan.py": ("plc", "benchmarks the scan task and the program in-process"),
    "benchmarks/opcua.py": ("plc gateway", "benchmarks the OPC-UA gateway beside a scan task"),
    "benchmarks/metrics.py": ("plc", "benchmarks the scan beside a scraped /metrics"),
    "benchmarks/can.py": ("plc gateway", "benchmarks the CAN link's codec and E2E"),
    "benchmarks/compost.py": ("plc gateway server", "benchmarks uplink, store and the scan"),
    "bench/compost_season.py": ("server", "a season's readings straight into the store"),
    "benchmarks/plant.py": ("gateway server", "bulk-loads the store; batches as the uplink's"),
    "bench/socketcan_checks.py": ("plc gateway", "the CAN link's socketcan paths, white-box"),
    "benchmarks/guard.py": ("guard", "times the guard process's detector in-process"),
    "benchmarks/record.py": ("guard", "times the guard's frame with and without its recording"),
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
            extra += ("plc.config",) if rel in PLC_CONFIG_READERS else ()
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


def test_plc_config_readers_still_read_it():
    """The PLC's sections are read by name; a file that no longer does loses the right."""
    for rel in PLC_CONFIG_READERS:
        path = ROOT / rel
        assert path.is_file(), rel
        assert "plc.config" in {m for _, m in _imports(path)}, f"{rel}: drop its exception"


# Library modules that still parse their own arguments: none left; argparse
# lives in turner/, one module per subcommand.
STILL_PARSING_ARGUMENTS: set[str] = set()


def test_only_the_applications_parse_arguments():
    """argparse belongs to turner/ (one module per subcommand): a library module
    exposes functions with typed parameters, never a parser."""
    parsing = set()
    for pkg in PACKAGES:
        if pkg == "turner":
            continue
        for path in sorted((ROOT / pkg).rglob("*.py")):
            if any(m == "argparse" for _, m in _imports(path)):
                parsing.add(str(path.relative_to(ROOT)))
    new = sorted(parsing - STILL_PARSING_ARGUMENTS)
    assert not new, f"argument parsing outside turner/: {new}"
    moved = sorted(STILL_PARSING_ARGUMENTS - parsing)
    assert not moved, f"no longer parse arguments, drop from the list: {moved}"


def _module_files() -> dict[str, Path]:
    """Every module of the packages by its dotted name (a package by its __init__)."""
    files = {}
    for pkg in PACKAGES:
        for path in (ROOT / pkg).rglob("*.py"):
            parts = path.relative_to(ROOT).with_suffix("").parts
            files[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return files


def import_graph() -> dict[str, set[str]]:
    """Module -> the project's modules it imports, at any depth of its body.

    Imports inside functions count too: a lazy import still makes the two
    modules need each other (the windrow run and the guard scenarios made a
    circle of lazy imports only); so do ``if TYPE_CHECKING`` ones. ``from
    pkg import name`` is an edge to ``pkg.name`` where that is a module, else
    to ``pkg``."""
    files = _module_files()
    graph: dict[str, set[str]] = {}
    for name, path in files.items():
        out: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                subs = {f"{node.module}.{a.name}" for a in node.names} & files.keys()
                out |= subs or ({node.module} & files.keys())
            elif isinstance(node, ast.Import):
                out |= {a.name for a in node.names} & files.keys()
        graph[name] = out - {name}
    return graph


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            v, edges = work[-1]
            w = next(edges, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(graph.get(w, ())))))
                elif w in on_stack:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                component = []
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    component.append(w)
                    if w == v:
                        break
                if len(component) > 1:
                    found.append(sorted(component))
    return found


def test_no_import_circles_anywhere():
    """No two modules need each other, directly or round a loop, inside a package too."""
    found = circles(import_graph())
    assert not found, "import circles:\n" + "\n".join(" <-> ".join(c) for c in found)


def test_the_circle_finder_finds_a_circle_inside_a_package_and_a_longer_loop():
    graph = {
        "bench.faults.rows": {"bench.faults.socketcan"},
        "bench.faults.socketcan": {"bench.faults.rows"},
        "a": {"b"},
        "b": {"c"},
        "c": {"a", "d"},
        "d": set(),
    }
    assert sorted(circles(graph)) == [
        ["a", "b", "c"],
        ["bench.faults.rows", "bench.faults.socketcan"],
    ]
    assert circles({"a": {"b"}, "b": set()}) == []
