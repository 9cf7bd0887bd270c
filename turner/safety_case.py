"""`turner safety`: the safety case, generated from the code and the tests.

``report`` joins the hazard register (safety/hazards.py) with the tests that
claim each hazard (``@pytest.mark.hazard("H3")``, found by an AST scan of
tests/, so nothing is imported or run), as Markdown or JSON. ``prove`` runs
the safety properties under the ``thorough`` hypothesis profile, ``explore``
the exhaustive mode-machine exploration, ``mutate`` the mutation run
(benchmarks/mutation.py). The report is generated, never written by hand, so it
cannot drift from the tests: tests/test_safety_case.py compares the committed
copy with a fresh one.
"""

from __future__ import annotations

import argparse
import ast
import importlib
import json
import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

from safety.hazards import BY_ID, HAZARDS
from turner.versions import made_with

ROOT = Path(__file__).resolve().parents[1]
TESTS_DIR = ROOT / "tests"
REPORT_MD = ROOT / "docs" / "safety-report.md"
REPORT_JSON = ROOT / "docs" / "safety-report.json"


@dataclass(frozen=True, slots=True)
class Claim:
    """One test that claims to prove one or more hazards."""

    nodeid: str
    hazards: tuple[str, ...]
    summary: str  # the docstring's first sentence ("" if none)


def _hazard_ids(node: ast.expr) -> tuple[str, ...] | None:
    """The ids of a ``pytest.mark.hazard("H1", ...)`` expression, else None."""
    if not isinstance(node, ast.Call):
        return None
    func = node.func
    if not (isinstance(func, ast.Attribute) and func.attr == "hazard"):
        return None
    mark = func.value
    if not (isinstance(mark, ast.Attribute) and mark.attr == "mark"):
        return None
    ids = []
    for arg in node.args:
        if not (isinstance(arg, ast.Constant) and isinstance(arg.value, str)):
            raise ValueError(f"line {node.lineno}: hazard ids must be string literals")
        ids.append(arg.value)
    return tuple(ids)


def _module_marks(tree: ast.Module) -> tuple[str, ...]:
    """Hazards of a module-level ``pytestmark = ...`` (one mark or a list)."""
    found: list[str] = []
    for stmt in tree.body:
        if isinstance(stmt, ast.Assign) and any(
            isinstance(t, ast.Name) and t.id == "pytestmark" for t in stmt.targets
        ):
            values = (
                stmt.value.elts if isinstance(stmt.value, ast.List | ast.Tuple) else [stmt.value]
            )
            for value in values:
                found.extend(_hazard_ids(value) or ())
    return tuple(found)


def _summary(fn: ast.FunctionDef | ast.AsyncFunctionDef) -> str:
    doc = " ".join((ast.get_docstring(fn) or "").split())
    end = doc.find(". ")
    return doc if end < 0 else doc[: end + 1]


def _claims_in(path: Path, rel: str) -> list[Claim]:
    tree = ast.parse(path.read_text(), filename=str(path))
    module_ids = _module_marks(tree)
    claims = []

    def visit(body: list[ast.stmt], prefix: str, inherited: tuple[str, ...]) -> None:
        for node in body:
            if isinstance(node, ast.ClassDef) and node.name.startswith("Test"):
                ids = [i for d in node.decorator_list for i in (_hazard_ids(d) or ())]
                visit(node.body, f"{prefix}{node.name}::", inherited + tuple(ids))
            elif isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef) and node.name.startswith(
                "test"
            ):
                ids = [i for d in node.decorator_list for i in (_hazard_ids(d) or ())]
                every = tuple(dict.fromkeys(inherited + tuple(ids)))
                if every:
                    claims.append(Claim(f"{rel}::{prefix}{node.name}", every, _summary(node)))

    visit(tree.body, "", module_ids)
    return claims


def collect_claims(tests_dir: Path = TESTS_DIR) -> list[Claim]:
    """Every test under ``tests_dir`` that carries a hazard mark, in file order."""
    claims: list[Claim] = []
    for path in sorted(tests_dir.rglob("test_*.py")):
        claims.extend(_claims_in(path, path.relative_to(tests_dir.parent).as_posix()))
    return claims


def resolve(reference: str) -> object:
    """The object a ``module:qualified.name`` reference names (raises if none)."""
    module_name, _, qualname = reference.partition(":")
    obj: object = importlib.import_module(module_name)
    for part in qualname.split("."):
        obj = getattr(obj, part)
    return obj


def problems(claims: list[Claim]) -> list[str]:
    """What makes the safety case incomplete: unknown ids, unclaimed hazards."""
    found = []
    for claim in claims:
        found.extend(
            f"{claim.nodeid} names unknown hazard {hid}"
            for hid in claim.hazards
            if hid not in BY_ID
        )
    claimed = {hid for claim in claims for hid in claim.hazards}
    found.extend(f"{h.id} ({h.name}) has no test" for h in HAZARDS if h.id not in claimed)
    return found


def report_data(claims: list[Claim]) -> dict:
    return {
        "hazards": [
            {
                "id": h.id,
                "name": h.name,
                "requirement": h.requirement,
                "enforced_by": list(h.enforced_by),
                "tests": [
                    {"nodeid": c.nodeid, "summary": c.summary} for c in claims if h.id in c.hazards
                ],
            }
            for h in HAZARDS
        ],
        "problems": problems(claims),
        "made_with": made_with(),  # exact versions (turner/versions.py)
    }


def report_markdown(claims: list[Claim]) -> str:
    data = report_data(claims)
    lines = [
        "# Safety case: hazards, requirements, code, tests",
        "",
        "Generated by `turner safety report` from `safety/hazards.py` and the",
        '`@pytest.mark.hazard("H..")` marks in `tests/`; do not edit by hand.',
        "The requirements in plain words are in [SAFETY.md](SAFETY.md).",
        "",
        "| hazard | name | enforced by | tests |",
        "| --- | --- | --- | --- |",
    ]
    for h in data["hazards"]:
        code = "<br>".join(f"`{ref}`" for ref in h["enforced_by"])
        lines.append(f"| {h['id']} | {h['name']} | {code} | {len(h['tests'])} |")
    for h in data["hazards"]:
        lines += ["", f"## {h['id']}: {h['name']}", "", h["requirement"], "", "Enforced by:"]
        lines += [f"- `{ref}`" for ref in h["enforced_by"]]
        lines += ["", "Proven by:"]
        for t in h["tests"]:
            summary = f": {t['summary']}" if t["summary"] else ""
            lines.append(f"- `{t['nodeid']}`{summary}")
        if not h["tests"]:
            lines.append("- **no test**")
    if data["problems"]:
        lines += ["", "## Problems", ""] + [f"- {p}" for p in data["problems"]]
    lines += ["", "## Made with", "", "The versions this report was generated and its tests run"]
    lines += ["with (requirements.lock pins them; `.ci/setup.sh` installs them):", ""]
    lines += [f"- {name} {version}" for name, version in data["made_with"].items()]
    return "\n".join(lines) + "\n"


def report_json(claims: list[Claim]) -> str:
    return json.dumps(report_data(claims), indent=2) + "\n"


# -- the command -------------------------------------------------------------------


def configure(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", required=True, metavar="ACTION")
    rep = sub.add_parser("report", help="the hazard table with code and tests (Markdown)")
    rep.add_argument("--json", action="store_true", help="print JSON instead of Markdown")
    rep.add_argument("--write", action="store_true", help="also write docs/safety-report.*")
    prove = sub.add_parser("prove", help="run the safety properties, thorough profile")
    prove.add_argument("--profile", default="thorough", help="hypothesis profile (thorough)")
    prove.add_argument("pytest_args", nargs="*", help="more pytest arguments")
    explore = sub.add_parser("explore", help="exhaustive exploration of the mode machine (JSON)")
    explore.add_argument(
        "--alphabet", choices=("suite", "small", "full"), default="small", help="(small)"
    )
    explore.add_argument("--out", type=Path, help="also write mode_space.{json,mmd,dot} here")
    mutate = sub.add_parser("mutate", help="mutation testing of safety/ and plc/program.py")
    mutate.add_argument("--max-children", type=int, default=1, help="mutmut workers (1)")
    mutate.add_argument("--summary-only", action="store_true", help="only read the last run")
    mutate.add_argument(
        "mutants",
        nargs="*",
        metavar="GLOB",
        help="only these mutants, e.g. 'safety.e2e.*' (default: every one)",
    )


def run(args: argparse.Namespace) -> int:
    if args.action == "report":
        claims = collect_claims()
        text = report_json(claims) if args.json else report_markdown(claims)
        if args.write:
            REPORT_MD.parent.mkdir(exist_ok=True)
            REPORT_MD.write_text(report_markdown(claims))
            REPORT_JSON.write_text(report_json(claims))
        sys.stdout.write(text)
        return 1 if problems(claims) else 0
    if args.action == "prove":
        cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-m", "safety"]
        cmd += [f"--hypothesis-profile={args.profile}", "--hypothesis-show-statistics"]
        cmd += ["-o", "timeout=0", *args.pytest_args, str(TESTS_DIR)]
        return subprocess.call(cmd, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
    if args.action == "explore":
        return _explore(args.alphabet, args.out)
    if args.action == "mutate":
        from benchmarks.mutation import mutate

        print(json.dumps(mutate(args.max_children, args.summary_only, args.mutants), indent=2))
        return 0
    raise AssertionError(args.action)


def _explore(alphabet_name: str, out_dir: Path | None) -> int:
    import time

    from plc.mode_space import ALPHABETS, dot, explore, mermaid, summary

    letters = ALPHABETS[alphabet_name]()
    start = time.perf_counter()
    result = explore(letters=letters)
    data = {"alphabet": alphabet_name, **summary(result, letters)}
    data["elapsed_s"] = round(time.perf_counter() - start, 1)
    text = json.dumps(data, indent=2) + "\n"
    sys.stdout.write(text)
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / f"mode_space_{alphabet_name}.json").write_text(text)
        (out_dir / f"mode_space_{alphabet_name}.mmd").write_text(mermaid(result))
        (out_dir / f"mode_space_{alphabet_name}.dot").write_text(dot(result))
    return 1 if result.violations or result.no_way_back else 0
