#!/usr/bin/env bash
# Set up everything turner needs on a fresh Debian/Ubuntu machine with Python 3.11+:
# the system library open3d needs (libusb-1.0-0) and a virtual environment in .venv
# with the project and its test tools. Safe to run again: it skips what is done.
set -euo pipefail
cd "$(dirname "$0")/.."

PY=${PYTHON:-python3}
if ! "$PY" -c 'import sys; sys.exit(sys.version_info < (3, 11))' 2>/dev/null; then
  echo "setup: Python 3.11 or newer is needed (found: $("$PY" --version 2>&1))" >&2
  exit 1
fi

if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then
  if [ "$(id -u)" = 0 ]; then
    echo "setup: installing libusb-1.0-0 (needed by open3d)"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq >/dev/null && apt-get install -y -qq libusb-1.0-0 >/dev/null
  else
    echo "setup: open3d needs the system library libusb-1.0-0; install it with:" >&2
    echo "  sudo apt-get install -y libusb-1.0-0" >&2
  fi
fi

# The compost data chain's tests need a real PostgreSQL server (started privately by
# the tests, never as a service) and a headless browser with its driver.
need=()
[ -x /usr/lib/postgresql/15/bin/initdb ] || ls /usr/lib/postgresql/*/bin/initdb >/dev/null 2>&1 || need+=(postgresql)
command -v chromium >/dev/null 2>&1 || need+=(chromium)
command -v chromedriver >/dev/null 2>&1 || need+=(chromium-driver)
# The vcan bench in a small VM (a kernel with CAN): qemu, a static busybox for its initramfs,
# cpio and kmod to build it, can-utils for candump (the bus's independent witness).
command -v qemu-system-x86_64 >/dev/null 2>&1 || need+=(qemu-system-x86)
[ -x /bin/busybox ] || [ -x /usr/bin/busybox ] || need+=(busybox-static)
command -v cpio >/dev/null 2>&1 || need+=(cpio)
command -v modprobe >/dev/null 2>&1 || [ -x /sbin/modprobe ] || need+=(kmod)
command -v candump >/dev/null 2>&1 || need+=(can-utils)
command -v tc >/dev/null 2>&1 || [ -x /sbin/tc ] || need+=(iproute2)
if [ ${#need[@]} -gt 0 ]; then
  if [ "$(id -u)" = 0 ]; then
    echo "setup: installing ${need[*]} (PostgreSQL, headless browser, VM for the vcan bench)"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq >/dev/null && apt-get install -y -qq "${need[@]}" >/dev/null
  else
    echo "setup: the storage, page and vcan VM tests need: sudo apt-get install -y ${need[*]}" >&2
  fi
fi

if [ ! -x .venv/bin/python ]; then
  echo "setup: creating .venv"
  "$PY" -m venv .venv
fi
# The dependencies come from requirements.lock (every distribution pinned with its
# hashes; .ci/lock.sh refreshes it), then the project itself with --no-deps: the same
# commit installs the same set on every machine. `turner doctor` compares the venv
# with the lock.
stamp=.venv/.turner-installed
want=$(cat pyproject.toml requirements.lock | sha256sum | cut -d' ' -f1)
if [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
  echo "setup: installing the locked dependencies into .venv (a few minutes the first time)"
  .venv/bin/python -m pip install -q --require-hashes --no-deps -r requirements.lock
  .venv/bin/python -m pip install -q --no-deps --no-build-isolation -e .
  echo "$want" > "$stamp"
fi
# An independent OPC-UA client for tests/test_opcua_peer.py: node-opcua, pinned, in a
# cache outside the repository (its tests are skipped, saying why, without node).
NPM_CACHE=${TURNER_NPM_CACHE:-$HOME/.cache/turner/npm}
NODE_OPCUA_VERSION=2.186.4
if command -v npm >/dev/null 2>&1; then
  have=$(cd "$NPM_CACHE" 2>/dev/null && node -p 'require("node-opcua/package.json").version' 2>/dev/null || true)
  if [ "$have" != "$NODE_OPCUA_VERSION" ]; then
    echo "setup: installing node-opcua $NODE_OPCUA_VERSION into $NPM_CACHE (the OPC-UA peer test)"
    mkdir -p "$NPM_CACHE"
    [ -f "$NPM_CACHE/package.json" ] || echo '{"name":"turner-peer","private":true}' > "$NPM_CACHE/package.json"
    (cd "$NPM_CACHE" && npm install --no-audit --no-fund --loglevel=error --save-exact \
      "node-opcua@$NODE_OPCUA_VERSION" >/dev/null) \
      || echo "setup: npm could not install node-opcua; the OPC-UA peer test will be skipped" >&2
  fi
  # axe-core for the HMI's accessibility check (tests/test_hmi_browser.py injects it)
  AXE_VERSION=4.14.1
  have=$(cd "$NPM_CACHE" 2>/dev/null && node -p 'require("axe-core/package.json").version' 2>/dev/null || true)
  if [ "$have" != "$AXE_VERSION" ]; then
    echo "setup: installing axe-core $AXE_VERSION into $NPM_CACHE (the HMI's accessibility check)"
    (cd "$NPM_CACHE" && npm install --no-audit --no-fund --loglevel=error --save-exact \
      "axe-core@$AXE_VERSION" >/dev/null) \
      || echo "setup: npm could not install axe-core; the HMI browser test will be skipped" >&2
  fi
else
  echo "setup: node/npm missing: the OPC-UA peer test (node-opcua) will be skipped" >&2
fi
# The vcan bench's VM is built on first use (`turner vm build`: Debian's
# kernel and a busybox initramfs into ~/.cache/turner/vm, ~70 MB); the default test
# run leaves its tests out until they are proven on an idle machine (`pytest -m vm`).
echo "setup: ready (.venv/bin/turner)"
