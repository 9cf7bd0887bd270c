"""Navigation's OPC-UA client and `turner nav`, against a real gateway on loopback."""

from __future__ import annotations

import asyncio
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from asyncua import ua

from dbc.contract import Mode
from gateway.opcua_server import OpcUaGateway
from gateway.users import UsersFileError, read_password
from nav.client import NavClient, NavClientError, call_operator, connect_client
from nav.script import ScriptError, load_script
from plc.image import InputImage, OutputImage
from tests.opcua_helpers import FakeClock, Pki, delta, free_port, make_config, wait_for

pytest_plugins = ["tests.opcua_fixtures"]
pytestmark = pytest.mark.timeout(90)

REPO = Path(__file__).resolve().parents[1]


def scan(gw: OpcUaGateway) -> InputImage:
    image = InputImage()
    gw.update_inputs(image)
    return image


@pytest.fixture
def gw(shared_gateway: OpcUaGateway) -> OpcUaGateway:
    """The module's gateway with the PLC in STOCK and nobody holding the authority."""
    shared_gateway.publish(OutputImage(), {})
    deadline = time.monotonic() + 3.0  # a closed connection releases it a moment later
    while shared_gateway.authority is not None and time.monotonic() < deadline:
        time.sleep(0.02)
    assert shared_gateway.authority is None
    return shared_gateway


def nav_client(gw: OpcUaGateway, pki: Pki, **kw: object) -> NavClient:
    return NavClient(
        gw.endpoint,
        pki.root,
        "navigation",
        pki.passwords["navigation"],
        50.0,
        **kw,  # type: ignore[arg-type]
    )


async def test_nav_client_commands_at_rate_and_follows_status(gw: OpcUaGateway, pki: Pki) -> None:
    statuses: list[tuple[str, object]] = []
    nav = nav_client(gw, pki, on_status=lambda k, v: statuses.append((k, v)), status_rescan_s=0.2)
    nav.set_command(0.3, -0.1, True)
    nav.start()
    try:
        assert await nav.wait_connected(10)
        assert await wait_for(lambda: scan(gw).nav.linear_mps == 0.3)
        beats = []
        for _ in range(25):  # 0.5 s of scans at 20 ms
            beats.append(scan(gw).nav.sequence)
            await asyncio.sleep(0.02)
        assert beats == sorted(beats)
        assert beats[-1] - beats[0] >= 10  # 50 Hz nominal: ~25 in 0.5 s (generous bound)
        assert gw.authority is not None and gw.authority["app_uri"] == "urn:turner:nav"
        nav_in = scan(gw).nav
        assert (nav_in.angular_radps, nav_in.drum_request) == (-0.1, True)
        gw.publish(OutputImage(mode=Mode.AUTO), {"odometry_m": 1.25})
        assert await nav.wait_status("Mode", lambda m: m == "AUTO", 5)
        assert await nav.wait_status("odometry_m", lambda v: v == 1.25, 5)
        assert ("Mode", "AUTO") in statuses
        assert nav.stats["commands_refused"] == 0 and nav.stats["commands_ok"] > 10
    finally:
        await nav.stop()


async def test_nav_client_reports_refused_commands(gw: OpcUaGateway, pki: Pki) -> None:
    nav = nav_client(gw, pki, subscribe_status=False)
    nav.set_command(5.0, 0.0)  # beyond EURange: the PLC refuses, nav reports it
    nav.start()
    try:
        assert await nav.wait_connected(10)
        assert await wait_for(lambda: nav.stats["commands_refused"] >= 3)
        result = nav.last_result
        assert result is not None
        assert result.StatusCode.value == ua.StatusCodes.BadInvalidArgument
        assert result.InputArgumentResults[0].value == ua.StatusCodes.BadOutOfRange
        assert scan(gw).nav.linear_mps != 5.0
    finally:
        await nav.stop()


async def test_nav_client_reconnects_after_the_server_restarts(pki: Pki) -> None:
    """Link loss: nav keeps retrying with backoff; the new server sees its heartbeat."""
    port = free_port()
    config = make_config(pki, port)
    first = OpcUaGateway(config, clock=FakeClock())
    first.start()
    nav = NavClient(
        first.endpoint,
        pki.root,
        "navigation",
        pki.passwords["navigation"],
        50.0,
        backoff_initial_s=0.1,
        backoff_max_s=0.4,
        subscribe_status=False,
    )
    nav.set_command(0.2, 0.0)
    nav.start()
    second: OpcUaGateway | None = None
    try:
        assert await nav.wait_connected(10)
        assert await wait_for(lambda: scan(first).nav.sequence > 5)
        await asyncio.to_thread(first.stop)
        assert await wait_for(lambda: not nav.connected, 5)
        last_beat = nav.sequence
        second = OpcUaGateway(config, clock=FakeClock())
        await asyncio.to_thread(second.start)
        assert await wait_for(lambda: nav.stats["connects"] == 2, 15)
        assert await wait_for(lambda: scan(second).nav.sequence > last_beat, 5)
        assert scan(second).nav.linear_mps == 0.2
        assert nav.stats["link_losses"] == 1
    finally:
        await nav.stop()
        first.stop()
        if second is not None:
            second.stop()


async def test_nav_client_reconnects_after_the_server_cuts_the_link(
    gw: OpcUaGateway, pki: Pki
) -> None:
    """The cut ends the authority; the new session takes it again (the PLC in STOCK)."""
    nav = nav_client(gw, pki, subscribe_status=False, backoff_initial_s=0.05)
    nav.start()
    try:
        assert await nav.wait_connected(10)
        assert await wait_for(lambda: nav.stats["commands_ok"] > 3)
        grant = scan(gw).nav.authority
        assert gw.disconnect_clients() >= 1
        assert await wait_for(lambda: nav.stats["connects"] == 2, 10)
        assert nav.stats["link_losses"] == 1
        beat = scan(gw).nav.sequence
        assert await wait_for(lambda: scan(gw).nav.sequence > beat)
        assert scan(gw).nav.authority == grant + 1
    finally:
        await nav.stop()


async def test_first_run_client_certificate_is_untrusted_until_an_admin_trusts_it(
    pki: Pki, tmp_path: Path
) -> None:
    """A client that makes its own certificate (no `turner certs`) is refused; its
    certificate waits in rejected/ until moved to trusted/."""
    root = tmp_path / "pki"
    shutil.copytree(pki.root, root)
    shutil.rmtree(root / "clients" / "nav")
    config = make_config(Pki(root, root / "users.toml", pki.passwords), free_port())
    gw = OpcUaGateway(config)
    await asyncio.to_thread(gw.start)
    try:
        with pytest.raises((ua.UaError, ConnectionError, TimeoutError)):
            await connect_client(gw.endpoint, root, "navigation", pki.passwords["navigation"])
        new_cert = (root / "clients" / "nav" / "cert.der").read_bytes()
        rejected = [p for p in (root / "rejected").iterdir() if p.read_bytes() == new_cert]
        assert len(rejected) == 1
        assert gw.counters["refused_certificate"] == 1
        # The administrator trusts it: no restart needed.
        rejected[0].rename(root / "trusted" / rejected[0].name)
        client = await connect_client(gw.endpoint, root, "navigation", pki.passwords["navigation"])
        await client.disconnect()
    finally:
        gw.stop()


async def test_call_operator_is_refused_for_a_viewer(gw: OpcUaGateway, pki: Pki) -> None:
    with pytest.raises(NavClientError, match="Arm refused"):
        await call_operator(gw.endpoint, pki.root, "viewer", pki.passwords["viewer"], "arm")
    assert not scan(gw).operator.arm


def _collect_scans(gw: OpcUaGateway, stop: threading.Event, seen: list[InputImage]) -> None:
    while not stop.is_set():
        seen.append(scan(gw))
        time.sleep(0.01)


def test_turner_nav_replays_a_script_and_calls_operator_methods(
    gw: OpcUaGateway, pki: Pki, tmp_path: Path
) -> None:
    """`turner nav` in real subprocesses: the script's commands arrive in order (with
    navigation's own credentials file, the default), then `turner nav --arm` with
    the operator's credentials given explicitly produces an arm pulse."""
    script = tmp_path / "s.csv"
    script.write_text("t_s,linear_mps,angular_radps,drum\n0,0.0,0,0\n0.4,0.3,0.1,1\n1.0,0,0,0\n")
    base = [sys.executable, "-m", "turner", "nav", "--endpoint", gw.endpoint]
    base += ["--pki-dir", str(pki.root)]
    seen: list[InputImage] = []
    stop = threading.Event()
    collector = threading.Thread(target=_collect_scans, args=(gw, stop, seen))
    collector.start()
    try:
        proc = subprocess.run(
            [*base, "--script", str(script)],
            capture_output=True,
            text=True,
            timeout=60,
            cwd=REPO,
        )
    finally:
        stop.set()
        collector.join()
    assert proc.returncode == 0, proc.stderr
    assert "0 refused" in proc.stdout
    commands = [(s.nav.linear_mps, s.nav.angular_radps, s.nav.drum_request) for s in seen]
    assert (0.3, 0.1, True) in commands
    first = commands.index((0.3, 0.1, True))
    assert commands[-1] == (0.0, 0.0, False) and first < len(commands) - 1
    beats = [s.nav.sequence for s in seen]
    beats = beats[next(i for i, b in enumerate(beats) if b != beats[0]) :]  # this process's
    assert beats == sorted(beats) and beats[-1] - beats[0] >= 20

    scan(gw)
    operator = ["--operator-password-file", str(pki.layout.credentials_file("operator"))]
    proc = subprocess.run(
        [*base, "--arm", *operator], capture_output=True, text=True, timeout=60, cwd=REPO
    )
    assert proc.returncode == 0, proc.stderr
    assert scan(gw).operator.arm is True


def test_turner_nav_never_arms_or_resets_with_navigations_credentials(
    gw: OpcUaGateway, pki: Pki, tmp_path: Path
) -> None:
    """Defect: `turner nav --reset --arm` read the operator's password from the
    passwords file navigation uses, so navigation could re-arm with no person.
    Now the operator's credentials come only from --operator-password-file:
    without it, or with navigation's own file, nothing reaches the PLC; and
    navigation refuses a password file that holds other users' passwords."""
    base = [sys.executable, "-m", "turner", "nav", "--endpoint", gw.endpoint]
    base += ["--pki-dir", str(pki.root)]
    nav_file = str(pki.layout.credentials_file("navigation"))
    shared = tmp_path / "passwords.toml"
    shared.write_text(
        "[passwords]\n"
        + "".join(f'{user} = "{pw}"\n' for user, pw in sorted(pki.passwords.items()))
    )
    script = tmp_path / "s.csv"
    script.write_text("t_s,linear_mps,angular_radps,drum\n0,0.0,0,0\n0.2,0,0,0\n")
    before = gw.counters
    cases = [
        (["--reset", "--arm"], "is an operator act"),
        (["--arm", "--operator-password-file", nav_file], "passwords.operator: no password"),
        (["--arm", "--operator-user", "navigation", "--operator-password-file", nav_file], ""),
        (["--script", str(script), "--password-file", str(shared)], "holds the passwords of"),
    ]
    for extra, message in cases:
        scan(gw)
        proc = subprocess.run([*base, *extra], capture_output=True, text=True, timeout=60, cwd=REPO)
        assert proc.returncode == 2, (extra, proc.stdout, proc.stderr)
        assert message in proc.stderr and "Traceback" not in proc.stderr, proc.stderr
        assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr
        op = scan(gw).operator
        assert not (op.arm or op.reset), extra
    assert delta(gw, before) == {}  # nothing reached the PLC, not even a refused call


def test_turner_nav_without_work_or_with_a_bad_script_explains(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[[step]]\nt_s = 0.0\nlinear_mps = nan\n")
    cmd = [sys.executable, "-m", "turner", "nav"]
    nothing = subprocess.run(cmd, capture_output=True, text=True, timeout=60, cwd=REPO)
    assert nothing.returncode == 2 and "nothing to do" in nothing.stderr
    badrun = subprocess.run(
        [*cmd, "--script", str(bad), "--pki-dir", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=REPO,
    )
    assert badrun.returncode == 2 and "linear_mps: must be finite" in badrun.stderr


# ------------------------------------------------------------------ scripts


def test_example_script_loads_and_holds_each_step() -> None:
    script = load_script(REPO / "bench" / "scenarios" / "example_nav.toml")
    assert script.steps[0].t_s == 0.0 and script.command_at(script.duration_s)[0] == 0.0
    assert script.command_at(0.5) == (0.0, 0.0, False)
    assert script.command_at(2.0) == (0.3, 0.0, False)
    assert script.command_at(5.0) == (0.3, 0.05, True)


def test_linear_interpolation(tmp_path: Path) -> None:
    path = tmp_path / "ramp.toml"
    path.write_text(
        'interpolate = "linear"\n'
        "[[step]]\nt_s = 0.0\nlinear_mps = 0.0\n"
        "[[step]]\nt_s = 2.0\nlinear_mps = 0.4\nangular_radps = 0.2\ndrum = true\n"
    )
    script = load_script(path)
    linear, angular, drum = script.command_at(1.0)
    assert (round(linear, 9), round(angular, 9), drum) == (0.2, 0.1, False)
    assert script.command_at(5.0) == (0.4, 0.2, True)


@pytest.mark.parametrize(
    ("name", "text", "message"),
    [
        ("a.toml", "[[step]]\nt_s = 1.0\nlinear_mps = 0.0\n", "first step must be at 0.0"),
        (
            "b.toml",
            "[[step]]\nt_s = 0.0\nlinear_mps = 0.0\n[[step]]\nt_s = 0.0\nlinear_mps = 0.1\n",
            "step 2: t_s: times must strictly increase",
        ),
        ("c.toml", "[[step]]\nt_s = 0.0\nlinear_mps = inf\n", "linear_mps: must be finite"),
        ("d.toml", "[[step]]\nt_s = 0.0\nlinear = 0.0\n", "linear: unknown key"),
        ("e.toml", "[[step]]\nt_s = 0.0\nlinear_mps = true\n", "expected a number"),
        ("f.toml", "speed = 1\n", "speed: unknown key"),
        ("g.csv", "t_s,linear_mps\n0,abc\n", "row 2: linear_mps: not a number"),
        ("h.csv", "t_s,linear_mps,drum\n0,0,maybe\n", "drum: expected true/false"),
        ("i.toml", "", "no steps"),
    ],
)
def test_bad_scripts_name_what_is_wrong(tmp_path: Path, name: str, text: str, message: str) -> None:
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(ScriptError, match=message):
        load_script(path)


def test_read_password_formats(tmp_path: Path) -> None:
    toml_file = tmp_path / "passwords.toml"
    toml_file.write_text('[passwords]\nnavigation = "abc"\n')
    assert read_password(toml_file, "navigation") == "abc"
    with pytest.raises(UsersFileError, match="passwords.viewer"):
        read_password(toml_file, "viewer")
    plain = tmp_path / "pw"
    plain.write_text("s3cret\n")
    assert read_password(plain, "navigation") == "s3cret"
