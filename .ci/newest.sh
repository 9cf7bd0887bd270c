#!/usr/bin/env bash
# Run the fast tests against the NEWEST versions pyproject.toml allows (no lock), in a
# temporary venv, and report what moved and what broke: the way to move the lock on
# purpose (then .ci/lock.sh --upgrade, or --upgrade-package NAME for one).
#
#   .ci/newest.sh [OUT_DIR]      default OUT_DIR: a temporary folder (printed)
#   NEWEST_TESTS="tests/test_x.py ..." .ci/newest.sh    other tests than FAST below
#
# Writes OUT_DIR/newest-freeze.txt, OUT_DIR/newest-pytest.txt and OUT_DIR/newest.md
# (the versions that differ from requirements.lock and the pytest summary). Exits 0
# when the fast tests pass on the newest versions, 1 when something broke.
set -uo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD
OUT=${1:-$(mktemp -d -t turner-newest-XXXX)}
mkdir -p "$OUT"
OUT=$(cd "$OUT" && pwd)
PY=${PYTHON:-python3}
# Fast: pure logic, the configuration, the codecs, the layers and the dependency
# rules, the store and the units/doctor/metrics of the deployment; no bench stacks.
FAST=${NEWEST_TESTS:-"tests/test_dbc.py tests/test_e2e.py tests/test_program_modes.py \
tests/test_safety_limiter.py tests/test_safety_watchdog.py tests/test_site_config.py \
tests/test_layers.py tests/test_dependencies.py tests/test_can_link.py tests/test_runtime.py \
tests/test_server_store.py tests/test_ekf.py tests/test_route.py tests/test_deploy_units.py \
tests/test_doctor.py tests/test_metrics.py"}
# NEWEST_VENV=DIR keeps the venv there (and reuses it when it exists: the tests again
# without a second install); by default it is temporary and removed.
if [ -n "${NEWEST_VENV:-}" ]; then
  VENV=$NEWEST_VENV
else
  VENV=$(mktemp -d -t turner-newest-venv-XXXX)
  trap 'rm -rf "$VENV"' EXIT
fi
# The tree as it is (tracked and new files), without the venv or the run folders.
SRC=$(mktemp -d -t turner-newest-src-XXXX)
git ls-files -z -co --exclude-standard | tar --null -T - -cf - | tar -xf - -C "$SRC"
if [ -x "$VENV/bin/python" ] && [ -f "$VENV/.newest-installed" ]; then
  status=$(cat "$VENV/.newest-installed")
else
  "$PY" -m venv "$VENV"
  echo "newest: installing the newest versions into $VENV (unlocked)"
  "$VENV/bin/python" -m pip install -q --upgrade pip >/dev/null 2>&1
  if ! "$VENV/bin/python" -m pip install -q --upgrade --upgrade-strategy eager "$SRC[test]" >"$OUT/newest-install.txt" 2>&1; then
    echo "newest: the unlocked install failed (see $OUT/newest-install.txt)"
    status=install-failed
  else
    status=installed
  fi
  echo "$status" > "$VENV/.newest-installed"
fi
[ -n "${NEWEST_INSTALL_ONLY:-}" ] && { echo "newest: installed ($status)"; exit 0; }
FAST=$(for f in $FAST; do [ -f "$SRC/$f" ] && echo "$f"; done)
"$VENV/bin/python" -m pip freeze --all --exclude turner > "$OUT/newest-freeze.txt"
rc=1
if [ "$status" = installed ]; then
  (cd "$SRC" && PYTHONPATH="$SRC" timeout 1800 "$VENV/bin/python" -m pytest -q -p no:cacheprovider \
    -m "not bench and not vm" $FAST) > "$OUT/newest-pytest.txt" 2>&1
  rc=$?
fi
"$PY" - "$ROOT/requirements.lock" "$OUT" "$rc" "$status" <<'PYEOF'
import re, sys
from pathlib import Path
lock_path, out, rc, status = Path(sys.argv[1]), Path(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
norm = lambda n: re.sub(r"[-_.]+", "-", n).lower()
def pins(text):
    return {norm(m.group(1)): m.group(2) for m in re.finditer(r"^([A-Za-z0-9_.\-]+)==([^\s;\\]+)", text, re.M)}
locked, newest = pins(lock_path.read_text()), pins((out / "newest-freeze.txt").read_text())
moved = sorted((n, locked[n], newest[n]) for n in locked.keys() & newest.keys() if locked[n] != newest[n])
added = sorted(newest.keys() - locked.keys() - {"pip", "setuptools", "wheel"})
gone = sorted(locked.keys() - newest.keys() - {"pip", "setuptools", "wheel"})
pytest_text = (out / "newest-pytest.txt").read_text() if (out / "newest-pytest.txt").exists() else ""
summary = [l for l in pytest_text.splitlines() if re.search(r"\d+ (passed|failed|error)", l)]
failed = [l for l in pytest_text.splitlines() if l.startswith(("FAILED", "ERROR"))]
lines = ["# The fast tests on the newest versions (unlocked)", "",
         f"install: {status}; pytest exit code: {rc}; " + (summary[-1] if summary else "no summary"), "",
         f"## {len(moved)} distributions at other versions than requirements.lock", "",
         "| distribution | locked | newest |", "| --- | --- | --- |"]
lines += [f"| {n} | {a} | {b} |" for n, a, b in moved]
lines += ["", f"new in the unlocked set: {', '.join(added) or 'none'}",
          f"locked but not installed: {', '.join(gone) or 'none'}", "", "## What broke", ""]
lines += [f"- {l}" for l in failed] or ["- nothing: the fast tests pass on the newest versions"]
(out / "newest.md").write_text("\n".join(lines) + "\n")
print("\n".join(lines))
PYEOF
echo "newest: report in $OUT/newest.md"
exit $([ "$rc" = 0 ] && echo 0 || echo 1)
