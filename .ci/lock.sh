#!/usr/bin/env bash
# Refresh requirements.lock, the whole dependency set (core + every extra + the test
# tools) pinned with hashes, for Linux x86_64 and Python 3.11 (the IIoT and navigation
# modules, the plant server and CI). uv resolves it; pip installs it (.ci/setup.sh,
# the deployment), so uv is needed only here.
#
#   .ci/lock.sh                    keep every pin, add what pyproject.toml newly needs
#   .ci/lock.sh --upgrade          move every pin to the newest version pyproject allows
#   .ci/lock.sh --upgrade-package cantools   move one
#   .ci/lock.sh -c FREEZE.txt      pin to a venv the suite has passed in (`pip freeze`)
#
# Before moving the lock on purpose, `.ci/newest.sh` runs the fast tests against the
# newest versions in a temporary venv and reports what broke.
set -euo pipefail
cd "$(dirname "$0")/.."
UV=${UV:-$(command -v uv || true)}
if [ -z "$UV" ]; then
  tools=${TMPDIR:-/tmp}/turner-lock-tools
  [ -x "$tools/bin/uv" ] || { python3 -m venv "$tools" && "$tools/bin/pip" install -q uv; }
  UV=$tools/bin/uv
fi
"$UV" pip compile pyproject.toml --extra test --generate-hashes \
  --python-version 3.11 --python-platform x86_64-manylinux_2_35 \
  --no-emit-index-url --custom-compile-command ".ci/lock.sh" \
  -o requirements.lock "$@"
echo "lock: requirements.lock ($(grep -c '^[A-Za-z0-9]' requirements.lock) distributions)"
