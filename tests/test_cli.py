"""The `turner` command as its users expect it: version, manual pages, exit codes."""

from __future__ import annotations

import subprocess
import sys

import pytest

from turner import __version__
from turner.cli import COMMANDS


def _turner(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "turner", *args], capture_output=True, text=True, timeout=120
    )


def test_version_and_unknown_command():
    assert _turner("--version").stdout.strip() == f"turner {__version__}"
    proc = _turner("no-such-command")
    assert proc.returncode == 2 and "invalid choice" in proc.stderr


@pytest.mark.parametrize("command", ["plc", "nav", "bench", "certs"])
def test_help_shows_the_manual_with_examples_and_exit_codes(command):
    proc = _turner(command, "--help")
    assert proc.returncode == 0, proc.stderr
    assert f"turner {command}" in proc.stdout
    assert "exit codes: 0" in proc.stdout and "--log-level" in proc.stdout
    assert proc.stdout.count("\n") > 20  # options and the module's own text


def test_every_command_has_a_manual():
    import importlib

    for name, (module, _help) in COMMANDS.items():
        assert (importlib.import_module(module).__doc__ or "").strip(), name


def test_log_level_reaches_the_command():
    proc = _turner("plc", "--simulate", "--log-level", "ERROR")
    assert proc.returncode == 0, proc.stderr
    assert " INFO " not in proc.stderr
    proc = _turner("plc", "--simulate", "--log-level", "LOUD")
    assert proc.returncode == 2 and "invalid choice" in proc.stderr


def test_every_configuration_key_has_a_description():
    """A key nobody explains is a key nobody sets right."""
    from plc.config import iter_keys

    missing = [key for key, info, _ in iter_keys() if not (info.description or "").strip()]
    assert not missing, f"keys without a description: {missing}"


def test_printed_defaults_load_back_to_exactly_the_defaults(tmp_path, capsys):
    """`turner config --defaults > turner.toml` gives a file that starts the PLC
    with the defaults: every key printed, each value read back equal."""
    from plc.config import TurnerConfig, iter_keys, load_config, unit_of
    from turner.cli import main

    assert main(["config", "--defaults"]) == 0
    text = capsys.readouterr().out
    path = tmp_path / "turner.toml"
    path.write_text(text)
    assert load_config(path) == TurnerConfig()
    for key, _info, _value in iter_keys():
        name = key.rsplit(".", 1)[-1]
        line = next(ln for ln in text.splitlines() if ln.startswith(f"{name} = "))
        if unit_of(name):
            assert f"[{unit_of(name)}]" in line, line
    capsys.readouterr()
    assert main(["config", "--check", str(path)]) == 0
    # Valid, but the defaults run AUTO without the protective field: said so.
    assert "warning: guard.enabled = false" in capsys.readouterr().err
