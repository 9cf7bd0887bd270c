"""An independent OPC-UA stack (node-opcua) against the real `turner plc`.

The peer has its own certificate (node-opcua makes it), is refused, and is
trusted the way README tells an operator: its certificate, stored by the
server in ``pki/rejected/``, moved to ``pki/trusted/`` (PkiLayout), with no
restart. Then it browses the Machinery and Turner objects, checks types,
units and ranges as Browse reports them, calls SetCommand with good and bad
arguments, and finds that navigation's certificate or credentials cannot
call Arm. node-opcua comes from .ci/setup.sh's cache (~/.cache/turner/npm,
pinned); without node or that cache the tests are skipped, saying why.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import shutil
import subprocess
import sys
import time
import tomllib
import uuid
from pathlib import Path
from typing import Any

import pytest
from asyncua import ua

from dbc.contract import Mode, SwitchState
from gateway.certs import PkiLayout, create_pki
from gateway.opcua_machinery import MODE_STATES, software_revision
from gateway.opcua_server import OpcUaGateway
from gateway.opcua_space import status_ranges
from tests.opcua_helpers import FakeClock, Pki, ScanLoop, command, connect, free_port, make_config

PEER = Path(__file__).parent / "peer" / "peer_client.cjs"
NPM_CACHE = Path(os.environ.get("TURNER_NPM_CACHE", Path.home() / ".cache" / "turner" / "npm"))
NODE = shutil.which("node")
_MISSING = (
    "node is not installed"
    if NODE is None
    else f"node-opcua is not in {NPM_CACHE} (run .ci/setup.sh)"
    if not (NPM_CACHE / "node_modules" / "node-opcua").is_dir()
    else ""
)
pytestmark = pytest.mark.skipif(bool(_MISSING), reason=_MISSING or "-")

ANALOG = "ns=0;i=2368"


class Peer:
    """One node-opcua process (loading node-opcua takes seconds on a busy machine);
    each step is one line to it and one JSON line back."""

    def __init__(self, endpoint: str, pki: Pki, own: Path) -> None:
        layout = pki.layout
        self.pki = pki
        self.proc = subprocess.Popen(
            [NODE, str(PEER), endpoint, str(pki.root), str(own)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env={
                **os.environ,
                "NODE_PATH": str(NPM_CACHE / "node_modules"),
                "PEER_NAV_CERT": str(layout.client_cert("nav")),
                "PEER_NAV_KEY": str(layout.client_key("nav")),
            },
        )
        assert self._answer()["step"] == "ready"

    def _answer(self) -> dict[str, Any]:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            if line.startswith("{"):
                return json.loads(line)
        raise AssertionError(f"the peer ended: {self.proc.stderr.read()[-2000:]}")  # type: ignore[union-attr]

    def step(self, what: str, user: str, nav: bool = False) -> dict[str, Any]:
        assert self.proc.stdin is not None
        line = f"{what} {user} {self.pki.passwords[user]}{' nav' if nav else ''}\n"
        self.proc.stdin.write(line)
        self.proc.stdin.flush()
        return self._answer()

    def close(self) -> None:
        with contextlib.suppress(OSError, ValueError):
            self.proc.stdin.write("quit\n")  # type: ignore[union-attr]
            self.proc.stdin.flush()  # type: ignore[union-attr]
        try:
            self.proc.wait(20)
        except subprocess.TimeoutExpired:
            self.proc.kill()


@pytest.fixture(scope="module")
def peer_pki(tmp_path_factory: pytest.TempPathFactory) -> Pki:
    """A PKI of this module's own: trusting the peer here changes no other test's."""
    root = tmp_path_factory.mktemp("peer-pki")
    create_pki(root, root / "users.toml")
    passwords: dict[str, str] = {}
    for path in sorted((root / "credentials").glob("*.toml")):
        passwords.update(tomllib.loads(path.read_text())["passwords"])
    return Pki(root, root / "users.toml", passwords)


def _trust_the_rejected(layout: PkiLayout) -> list[str]:
    """What README tells an operator: move pki/rejected/<thumbprint>.der to pki/trusted/."""
    moved = []
    for path in sorted(layout.rejected_dir.glob("*.der")):
        shutil.move(str(path), layout.trusted_dir / path.name)
        moved.append(path.name)
    return moved


def test_an_independent_client_is_refused_trusted_without_a_restart_and_finds_the_contract(
    peer_pki: Pki, tmp_path: Path
) -> None:
    t0 = time.monotonic()
    port = free_port()
    toml = tmp_path / "turner.toml"
    toml.write_text(
        f'[opcua]\nendpoint = "opc.tcp://127.0.0.1:{port}"\npki_dir = "{peer_pki.root}"\n'
        f'users_file = "{peer_pki.users_file}"\n[can]\ninterface = "virtual"\n'
        f'channel = "peer-{uuid.uuid4().hex}"\nlog_dir = "{tmp_path}"\n'
    )
    plc = subprocess.Popen(
        [sys.executable, "-m", "turner", "plc", "--config", str(toml)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    endpoint = f"opc.tcp://127.0.0.1:{port}"
    own = tmp_path / "peer-pki"
    layout = peer_pki.layout
    checked: list[str] = []
    client = Peer(endpoint, peer_pki, own)
    try:
        assert plc.stdout is not None
        for line in plc.stdout:
            if line.startswith("READY"):
                break
        # The communication process listens a little after READY.
        deadline = time.monotonic() + 60
        while True:
            first = client.step("connect", "viewer")
            if "ECONNREFUSED" not in first.get("error", ""):
                break
            assert time.monotonic() < deadline, first
            time.sleep(0.5)
        t_ready = time.monotonic() - t0

        # 1. Its own certificate: refused, and kept in pki/rejected/ for review.
        assert first["connected"] is False, first
        moved = _trust_the_rejected(layout)
        assert len(moved) == 1, moved
        checked.append(f"untrusted own certificate refused, stored as pki/rejected/{moved[0]}")

        # 2. Moved to pki/trusted/: accepted at once, the PLC not restarted.
        result = client.step("check", "navigation")
        assert result["connected"] is True and "error" not in result, result
        assert plc.poll() is None
        checked.append("certificate moved to pki/trusted/: connected, no restart")

        # 3. Machinery: the machine, its identification, its states in STOCK.
        m = result["machine"]
        ident = m["identification"]
        assert ident["Manufacturer"] == "turner" and ident["SerialNumber"]
        assert ident["SoftwareRevision"] == software_revision()
        assert ident["ProductInstanceUri"].startswith("urn:")
        assert m["MachineryItemState"]["current"] == m["MachineryItemState"]["id"]
        assert m["MachineryItemState"]["current"] == MODE_STATES[Mode.STOCK][0]
        assert m["MachineryOperationMode"]["current"] == MODE_STATES[Mode.STOCK][1]
        assert m["organizes"] == ["Turner"]
        checked.append(f"Machines/CompostTurner: {ident}, item state and operation mode in STOCK")

        # 4. Types as Browse reports them: the node's own, AnalogItems with units/ranges.
        variables = result["variables"]
        disagree = {k: v for k, v in variables.items() if v["browseType"] != v["ownType"]}
        assert disagree == {}
        config = make_config(peer_pki, port)
        limits = config.limits.drum_off
        for name, want in (
            ("Command.LinearVelocity", ("m/s", [-limits.max_reverse_mps, limits.max_linear_mps])),
            (
                "Command.AngularVelocity",
                ("rad/s", [-limits.max_angular_radps, limits.max_angular_radps]),
            ),
        ):
            v = variables[name]
            assert (v["browseType"], v.get("unit"), v.get("range")) == (ANALOG, *want), name
        ranges = status_ranges(config)
        for key, rng in ranges.items():
            v = variables.get(f"Status.{key}")
            if v is None:  # published a moment after the start; the fixed ones are there
                assert key.endswith(("_us", "_mps", "_rps")), key
                continue
            assert v["browseType"] == ANALOG and v["range"] == pytest.approx(list(rng)), key
        with_units = {k for k, v in variables.items() if "unit" in v}
        assert all(variables[k]["browseType"] in (ANALOG, "ns=0;i=15318") for k in with_units)
        checked.append(
            f"{len(variables)} Command/Status variables: browse type = own type; "
            f"{len(with_units)} with units, AnalogItems with EURange from the limits"
        )

        # 5. SetCommand, good and bad: each status code.
        calls = {k: v["status"] for k, v in result["calls"].items()}
        assert calls == {
            "good": "Good",
            "nan": "BadInvalidArgument",
            "out_of_range": "BadInvalidArgument",
            "wrong_type": "BadInvalidArgument",
            "missing": "BadArgumentsMissing",
            "too_many": "BadTooManyArguments",
            "good_again": "Good",
            "replay": "BadInvalidArgument",
            "on_turner": "BadMethodInvalid",
        }
        assert result["calls"]["nan"]["args"][0] == "BadOutOfRange"
        assert result["calls"]["wrong_type"]["args"][0] == "BadTypeMismatch"
        assert result["calls"]["replay"]["args"][3] == "BadSequenceNumberInvalid"
        assert result["statusWrite"] == "BadNotWritable"
        checked.append(f"SetCommand: {calls}; Status write: BadNotWritable")

        # 6. Arm: never from navigation's certificate, never with navigation's user.
        with_nav_cert = client.step("arm", "operator", nav=True)
        with_nav_user = client.step("arm", "navigation")
        assert with_nav_cert.get("arm") == "BadUserAccessDenied", with_nav_cert
        assert with_nav_user.get("arm") == "BadUserAccessDenied", with_nav_user
        checked.append(
            "Arm with navigation's certificate + operator's user: BadUserAccessDenied; "
            "with the peer's certificate + navigation's user: BadUserAccessDenied"
        )
    finally:
        client.close()
        plc.terminate()
        try:
            plc.wait(30)
        except subprocess.TimeoutExpired:
            plc.kill()
    elapsed = time.monotonic() - t0
    print(f"\npeer interop (node-opcua) against turner plc: ready after {t_ready:.1f} s")
    for line in checked:
        print(f"  ok  {line}")
    print(f"  total {elapsed:.1f} s")


async def test_the_peer_sees_the_machine_follow_the_plc_through_its_modes(
    peer_pki: Pki, tmp_path: Path
) -> None:
    """The real program scanned against a real gateway (ScanLoop, the test's clock)
    through STOCK, AUTO, MAINTENANCE and FAULT; in each the peer browses
    Objects/Machines. With TURNER_PEER_RESULTS set, the browses go to that file."""
    clock = FakeClock()
    gw = OpcUaGateway(make_config(peer_pki, free_port()), clock=clock)
    gw.start()
    client = await asyncio.to_thread(Peer, gw.endpoint, peer_pki, tmp_path / "peer-pki")
    loop = ScanLoop(gw, clock, gw.config)
    views: dict[str, Any] = {}

    async def browse(label: str) -> None:
        for _ in range(10):
            loop.scan()
        await asyncio.sleep(0.2)  # two status publishes
        assert loop.out.mode.name == label, (label, loop.out)
        result = await asyncio.to_thread(client.step, "machine", "viewer")
        if not result["connected"] and _trust_the_rejected(peer_pki.layout):
            result = await asyncio.to_thread(client.step, "machine", "viewer")
        assert result["connected"], result
        m = result["machine"]
        want = MODE_STATES[Mode[label]]
        assert (m["MachineryItemState"]["current"], m["MachineryOperationMode"]["current"]) == want
        assert m["MachineryItemState"]["id"] == want[0]
        assert m["MachineryOperationMode"]["id"] == want[1]
        views[label] = m

    nav = await connect(gw, peer_pki)
    operator = await connect(gw, peer_pki, user="operator", app="hmi")
    try:
        ns = await operator.get_namespace_index("urn:turner:plc")
        turner = operator.get_node(ua.NodeId("Turner", ns))
        await browse("STOCK")
        seq = 0
        for i in range(400):
            if i % 2 == 0:
                seq += 1
                assert await command(nav, 0.0, 0.0, False, seq) == ua.StatusCodes.Good
            if i == 40:
                await turner.call_method(f"{ns}:Arm")
            if loop.scan().mode is Mode.AUTO and i > 60:
                break
        assert loop.out.mode is Mode.AUTO, loop.out
        # Frozen in AUTO while the peer browses: the test's clock stands still.
        await asyncio.sleep(0.2)
        result = await asyncio.to_thread(client.step, "machine", "viewer")
        assert result["connected"], result
        assert result["machine"]["MachineryItemState"]["current"] == "Executing"
        views["AUTO"] = result["machine"]
        loop.image.panel.maintenance_switch = SwitchState.ON
        for _ in range(600):
            if loop.scan().mode is Mode.MAINTENANCE:
                break
        await browse("MAINTENANCE")
        loop.image.panel.maintenance_switch = SwitchState.OFF
        for i in range(200):  # the switch off and the operator's reset: STOCK again
            if i == 5:
                await turner.call_method(f"{ns}:ResetFault")
            if loop.scan().mode is Mode.STOCK:
                break
        assert loop.out.mode is Mode.STOCK, loop.out
        loop.image.panel.estop = SwitchState.ON
        for _ in range(100):
            if loop.scan().mode is Mode.FAULT:
                break
        await browse("FAULT")
    finally:
        client.close()
        await nav.disconnect()
        await operator.disconnect()
        gw.stop()
    out = os.environ.get("TURNER_PEER_RESULTS")
    if out:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        Path(out).write_text(json.dumps(views, indent=2, sort_keys=True) + "\n")
    print()
    for label, m in views.items():
        print(
            f"  {label:12s} MachineryItemState={m['MachineryItemState']['current']:13s} "
            f"MachineryOperationMode={m['MachineryOperationMode']['current']}"
        )
