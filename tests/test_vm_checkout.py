"""The VM of bench/vm.py sees the checkout wherever it is, also under the host's /tmp.

The guest's root is the host's over 9p, but with its own tmpfs on /tmp and
/run: a fresh clone under /tmp (CI's) was not there, and the job could not
even ``cd`` into it (exit 125). The checkout, the working directory and the
Python environment are their own read-only shares, mounted at their paths
after the guest's tmpfs mounts.

Offline: which folders are shared and how the guest mounts them. Marker
``vm``: one VM boot from a copy of the checkout under /tmp, a short command
that shows the guest is in that folder and imports from it.
"""

from __future__ import annotations

import os
import shlex
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from bench import vm

ROOT = Path(__file__).resolve().parents[1]


def test_a_checkout_under_tmp_is_its_own_share(monkeypatch):
    clone = Path("/tmp/ci-clone/turner")
    monkeypatch.setattr(vm, "checkout_root", lambda: clone)
    monkeypatch.setattr(sys, "prefix", str(clone / ".venv"))
    # the venv inside the checkout and the working directory inside it need no share
    assert vm.read_only_shares(clone / "tests") == [clone]
    # a working directory elsewhere and a virtualenv elsewhere are shared too
    monkeypatch.setattr(sys, "prefix", "/tmp/venvs/turner")
    shares = vm.read_only_shares(Path("/tmp/work"))
    assert set(shares) == {clone, Path("/tmp/work"), Path("/tmp/venvs/turner")}
    # inside the read-write share: already there
    assert vm.read_only_shares(clone, writable=Path("/tmp/ci-clone")) == [Path("/tmp/venvs/turner")]
    # the root itself is the root share
    assert Path("/") not in vm.read_only_shares(Path("/"))


def test_a_path_with_whitespace_is_refused_naming_it(monkeypatch):
    monkeypatch.setattr(vm, "checkout_root", lambda: Path("/tmp/my clone/turner"))
    with pytest.raises(vm.VmError, match="/tmp/my clone/turner.*whitespace"):
        vm.read_only_shares(Path("/tmp/my clone/turner"))


def test_the_guest_mounts_the_shares_over_its_own_tmp(tmp_path):
    init = vm.INIT
    # after the guest's tmpfs on /tmp, read-only, at the same path
    assert init.index("mount -t tmpfs tmpfs /host/tmp") < init.index("ro$i /host$RO")
    assert init.index("ro$i /host$RO") < init.index("job /host$JOB")  # writable inside: later
    assert f"for i in {' '.join(map(str, range(vm.MAX_READ_ONLY_SHARES)))}; do" in init
    clone = Path("/tmp/ci-clone/turner")
    args = vm._qemu_args(tmp_path, tmp_path / "job", None, "tcg", [clone])
    append = args[args.index("-append") + 1]
    assert f"turner.ro0={clone}" in append.split()
    assert any(
        a.startswith(f"local,path={clone},mount_tag=ro0,") and "readonly=on" in a for a in args
    )


@pytest.mark.vm
@pytest.mark.timeout(1500)
def test_the_vm_runs_from_a_checkout_under_tmp():
    """A copy of the checkout under /tmp (as CI's fresh clone is): `turner vm run`
    from it boots, the guest's working directory is that folder, and python
    imports the project from it."""
    why = vm.available()
    if why and not os.environ.get("CI"):
        pytest.skip(f"the VM cannot run here ({why}); .ci/setup.sh installs it as root")
    base = Path(tempfile.mkdtemp(prefix="turner-clone-", dir="/tmp"))
    clone = base / "turner"
    try:
        shutil.copytree(
            ROOT,
            clone,
            ignore=shutil.ignore_patterns(
                ".git", ".venv", "runs", "__pycache__", ".pytest_cache", ".ruff_cache"
            ),
        )
        code = "import bench.vm, sys; print('imports', bench.vm.__file__)"
        probe = f"pwd; {shlex.quote(sys.executable)} -c {shlex.quote(code)}"
        env = {**os.environ, "PYTHONPATH": str(clone)}
        proc = subprocess.run(
            [sys.executable, "-m", "turner", "vm", "run", "--timeout-s", "900", "--"]
            + ["sh", "-c", probe],
            cwd=clone,
            env=env,
            capture_output=True,
            text=True,
            timeout=1400,
        )
        assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
        lines = proc.stdout.splitlines()
        assert lines[0] == str(clone), lines
        assert f"imports {clone}/bench/vm.py" in lines, lines
        assert "booted (tcg)" in proc.stderr or "booted (kvm)" in proc.stderr
    finally:
        shutil.rmtree(base, ignore_errors=True)
