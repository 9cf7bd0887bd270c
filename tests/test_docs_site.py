"""The documentation site builds with `mkdocs build --strict`, and the README points into it.

The site is built once, into a temporary folder, by the same command a reader runs.
Strict mode turns every warning into a failure, and mkdocs.yml's `validation` makes
warnings of what mkdocs can check: a link to a page that does not exist, a link to a
heading that does not exist (anchors), a page left out of the navigation, an absolute
link. Files outside docs/ (the code, `results/<date>/...`) are not part of the site:
mkdocs cannot check them and they would be dead links on the built site, so the pages
name them as code spans, never as links (mkdocs reports such a link as not found, and
`test_no_page_links_out_of_the_site` names each one). The README is not part of the
site: its links into docs/ are checked here, file by file.

The configuration reference is generated when the site is built (docs/hooks/
config_reference.py), so it cannot be stale; the build test checks that every key of
`turner config --defaults` is on the built page.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
LINK = re.compile(r"(?<!!)\[[^\]]*\]\(([^)\s]+)\)|!\[[^\]]*\]\(([^)\s]+)\)")
GENERATED = ("safety-report.md",)
QUICK_START = (
    "bash .ci/setup.sh && .venv/bin/turner bench windrow --windrows 2,4",
    "bash .ci/setup.sh && .venv/bin/python -m pytest -q && .venv/bin/python -m pytest -q -m vm",
)  # written by `turner safety report --write`

# The parts a reader looks for, one page each (file in docs/).
PARTS = (
    "architecture.md",
    "plc.md",
    "safety.md",
    "SAFETY.md",
    "safety-report.md",
    "can.md",
    "opcua.md",
    "opcua-clients.md",
    "navigation.md",
    "windrows.md",
    "protective-field.md",
    "compost.md",
    "bench.md",
    "recording.md",
    "benchmarks.md",
    "configuration.md",
    "install.md",
    "deploy.md",
    "plc-isolation.md",
)


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("site")
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "mkdocs",
            "build",
            "--strict",
            "--config-file",
            str(ROOT / "mkdocs.yml"),
            "--site-dir",
            str(out),
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
        # Material's banner about MkDocs 2.0 is not a build warning; its switch is this.
        env={**os.environ, "NO_MKDOCS_2_WARNING": "1"},
    )
    log = proc.stdout + proc.stderr
    assert proc.returncode == 0, log[-5000:]
    assert not re.search(r"^(WARNING|ERROR)\b", log, re.M), log[-5000:]
    return out


class _Loader(yaml.SafeLoader):
    """mkdocs.yml's `!!python/name:` tags (the mermaid fence) read as None."""


_Loader.add_multi_constructor("tag:yaml.org,2002:python/", lambda loader, suffix, node: None)


def _nav_files(nav) -> list[str]:
    files = []
    for item in nav:
        value = next(iter(item.values())) if isinstance(item, dict) else item
        files += _nav_files(value) if isinstance(value, list) else [value]
    return files


def _links(text: str) -> list[str]:
    text = re.sub(r"```.*?```", "", text, flags=re.S)  # code blocks are not links
    text = re.sub(r"`[^`\n]*`", "", text)  # nor are code spans
    return [a or b for a, b in LINK.findall(text)]


def test_the_site_builds_strict_with_every_page_and_the_generated_configuration(site):
    for part in PARTS:
        page = "index.html" if part == "index.md" else Path(part).stem + "/index.html"
        assert (site / page).is_file(), f"{part} was not built"
    html = (site / "configuration" / "index.html").read_text()
    defaults = subprocess.run(
        [sys.executable, "-m", "turner", "config", "--defaults"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
        timeout=120,
    ).stdout

    def keys(table: dict, prefix: str = ""):
        for name, value in table.items():
            key = f"{prefix}{name}"
            yield from keys(value, key + ".") if isinstance(value, dict) else [key]

    missing = [k for k in keys(tomllib.loads(defaults)) if f"<code>{k}</code>" not in html]
    assert not missing, f"keys of `turner config --defaults` not on the page: {missing}"
    assert "limit_tracks" in (site / "api" / "safety" / "index.html").read_text()


def test_every_part_is_a_page_in_the_navigation():
    config = yaml.load((ROOT / "mkdocs.yml").read_text(), Loader=_Loader)
    assert config["theme"]["name"] == "material"
    assert config["docs_dir"] == "docs"
    nav = _nav_files(config["nav"])
    for part in ("index.md", *PARTS):
        assert part in nav, f"{part} is not in mkdocs.yml's nav"
        assert (DOCS / part).is_file(), part


def test_no_page_links_out_of_the_site():
    bad = []
    for page in sorted(DOCS.rglob("*.md")):
        for target in _links(page.read_text()):
            if re.match(r"[a-z]+:", target) or target.startswith("#"):
                continue  # a web address, or a heading on the same page
            path = (page.parent / target.split("#")[0]).resolve()
            if not path.is_relative_to(DOCS):
                bad.append(f"{page.relative_to(ROOT)}: {target}")
    assert not bad, "links out of docs/ (write them as code spans): " + ", ".join(bad)


def test_the_readme_is_short_and_its_links_reach_the_site():
    readme = (ROOT / "README.md").read_text()
    assert len(readme.splitlines()) <= 250
    # The quick start's two commands, exactly.
    for command in QUICK_START:
        assert f"\n```\n{command}\n```\n" in readme, command
    links = [t for t in _links(readme) if not re.match(r"[a-z]+:", t)]
    assert links, "the README links to no page"
    for target in links:
        assert (ROOT / target.split("#")[0]).is_file(), f"README links to {target}: no such file"


def test_no_tracker_words_in_the_readme_or_the_pages():
    """Pages name capabilities, not tracker numbers (the generated safety report
    takes its words from the tests' docstrings and is checked with them)."""
    pages = [ROOT / "README.md"] + [
        p for p in sorted(DOCS.rglob("*.md")) if p.name not in GENERATED
    ]
    bad = [
        f"{p.relative_to(ROOT)}:{n}"
        for p in pages
        for n, line in enumerate(p.read_text().splitlines(), 1)
        if re.search(r"issue \d+", line, re.I)
    ]
    assert not bad, bad
