"""MkDocs hook: the configuration reference, generated when the site is built.

docs/configuration.md holds the prose and one marker line; at build time the
marker becomes one table per section (key, default, unit, description, who
reads it) and the whole of `turner config --defaults`, both made from the same
pydantic models that `plc.config.defaults_toml` prints. The reference cannot go
stale: there is no committed copy of it.
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PAGE = "configuration.md"
MARKER = "<!-- generated: turner config --defaults -->"

# This checkout's code, not another installed copy of the project.
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def render() -> str:
    """The reference as Markdown: per section a table, then the defaults file."""
    from plc.config import TurnerConfig, _toml_value, defaults_toml, unit_of
    from safety.params import Strict
    from siteconf.config import SiteConfig

    site_sections = set(SiteConfig.model_fields)
    out: list[str] = []

    def emit(model: Strict, prefix: str, top: str) -> None:
        scalars, tables = [], []
        for name, info in type(model).model_fields.items():
            value = getattr(model, name)
            (tables if isinstance(value, Strict) else scalars).append((name, info, value))
        if scalars:
            readers = (
                "Shared: every process reads and checks it (`siteconf/config.py`)."
                if top in site_sections
                else "The PLC's own: only the PLC reads it (`plc/config.py`)."
            )
            out.append(f"### `[{prefix}]`")
            out.append("")
            doc = (type(model).__doc__ or "").strip().split("\n\n")[0]
            if doc:
                out.append(" ".join(line.strip() for line in doc.splitlines()))
                out.append("")
            out.append(readers)
            out.append("")
            out.append("| key | default | unit | description |")
            out.append("| --- | --- | --- | --- |")
            for name, info, value in scalars:
                unit = unit_of(name)
                text = info.description or ""
                if unit and text.startswith(unit + ":"):
                    text = text[len(unit) + 1 :].strip()
                default = _toml_value(value)
                out.append(
                    f"| `{prefix}.{name}` | `{_cell(default)}` | {_cell(unit)} | {_cell(text)} |"
                )
            out.append("")
        for name, _info, value in tables:
            emit(value, f"{prefix}.{name}", top)

    config = TurnerConfig()
    for name in type(config).model_fields:
        value = getattr(config, name)
        if isinstance(value, Strict):
            emit(value, name, name)

    out.append("## The whole file")
    out.append("")
    out.append("`turner config --defaults` prints exactly this:")
    out.append("")
    out.append("```toml")
    out.append(defaults_toml())
    out.append("```")
    return "\n".join(out) + "\n"


def on_page_markdown(markdown: str, page, config, files) -> str:
    if page.file.src_uri != PAGE:
        return markdown
    if MARKER not in markdown:
        from mkdocs.exceptions import PluginError

        raise PluginError(f"{PAGE}: the marker {MARKER!r} is missing")
    return markdown.replace(MARKER, render())
