"""The OPC-UA client navigation uses to command the PLC.

`NavClient` connects with its application certificate (Basic256Sha256
SignAndEncrypt, the server certificate pinned from the PKI directory) and
its user, sends the whole command at a fixed rate as ONE call of
``Command/SetCommand(linear, angular, drum, sequence)`` (the sequence
strictly increasing), subscribes to the PLC's Status, and reconnects with
exponential backoff after a link loss. Its session holds the PLC's command
authority from its first accepted command until it closes or stops
commanding; meanwhile the PLC safe-stops on its command watchdog and does
not resume on its own: re-arming is an operator act (`call_operator`, with
the operator's credentials, never navigation's).

Only the protocol is shared with the PLC: names come from the contract
(gateway/opcua_contract.py); node ids are resolved by browse path at every
connect.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import random
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from asyncua import Client, Node, ua
from asyncua.crypto.security_policies import SecurityPolicyBasic256Sha256

from gateway.certs import PkiLayout, ensure_client_certificate
from gateway.opcua_contract import (
    CLIENT_APPS,
    COMMAND,
    NAMESPACE_URI,
    OPERATOR_METHODS,
    SEQUENCE_MAX,
    SET_COMMAND,
    STATUS,
    TURNER,
)
from plc.emulation import startup_scale

# Each OPC-UA request's timeout; longer only in the emulated VM (plc.emulation),
# where a request waits seconds for a CPU.
REQUEST_TIMEOUT_S = 2.0


def _request_timeout_s(timeout_s: float | None) -> float:
    return REQUEST_TIMEOUT_S * startup_scale() if timeout_s is None else timeout_s


# asyncua's own link check reads the server's state every interval and drops
# the link when one read takes longer: asyncua's default, longer only in the
# emulated VM, where one read waited more than 1 s and navigation lost its link
# (and its command authority) right after connecting.
HEALTH_PROBE_S = 1.0


def health_probe_s() -> float:
    return HEALTH_PROBE_S * startup_scale()


_log = logging.getLogger(__name__)
_LINK_ERRORS = (ConnectionError, OSError, asyncio.TimeoutError, ua.UaError)


class NavClientError(RuntimeError):
    """Setup that cannot work (missing server certificate, refused method...)."""


async def connect_client(
    endpoint: str,
    pki_dir: str | Path,
    user: str,
    password: str,
    app: str = "nav",
    timeout_s: float | None = None,
) -> Client:
    """A connected asyncua Client: SignAndEncrypt, pinned server certificate, user login.

    Creates this application's certificate on first run; a certificate the
    server does not trust yet is refused until an administrator moves it
    from the PLC's pki/rejected/ to pki/trusted/ (or runs `turner certs`).
    """
    layout = PkiLayout(Path(pki_dir))
    if not layout.pinned_server_cert.is_file():
        raise NavClientError(
            f"no pinned PLC certificate at {layout.pinned_server_cert}: run `turner certs` "
            "or copy the PLC's pki/server/cert.der there"
        )
    if ensure_client_certificate(layout, app, trust=False):
        _log.warning(
            "created a new %s certificate %s: the PLC must trust it before it can connect",
            app,
            layout.client_cert(app),
        )
    client = Client(
        endpoint, timeout=_request_timeout_s(timeout_s), watchdog_intervall=health_probe_s()
    )
    client.application_uri = CLIENT_APPS[app]
    client.name = client.description = f"turner {app}"
    client.session_timeout = 30_000  # ms: a dead session is dropped soon after a link loss
    await client.set_security(
        SecurityPolicyBasic256Sha256,
        str(layout.client_cert(app)),
        str(layout.client_key(app)),
        server_certificate=str(layout.pinned_server_cert),
        mode=ua.MessageSecurityMode.SignAndEncrypt,
    )
    client.set_user(user)
    client.set_password(password)
    await client.connect()
    return client


async def turner_node(client: Client, *path: str) -> Node:
    """The node at Objects/Turner/<path...> in the PLC's namespace."""
    ns = await client.get_namespace_index(NAMESPACE_URI)
    return await client.nodes.objects.get_child([f"{ns}:{TURNER}", *(f"{ns}:{p}" for p in path)])


async def call_operator(
    endpoint: str, pki_dir: str | Path, user: str, password: str, action: str, app: str = "hmi"
) -> None:
    """Call Arm, Disable or ResetFault ("arm" / "disable" / "reset") as ``user``."""
    method = OPERATOR_METHODS[action]
    client = await connect_client(endpoint, pki_dir, user, password, app=app)
    try:
        turner = await turner_node(client)
        ns = await client.get_namespace_index(NAMESPACE_URI)
        try:
            await turner.call_method(f"{ns}:{method}")
        except ua.UaStatusCodeError as err:
            raise NavClientError(f"{method} refused: {err}") from None
    finally:
        await client.disconnect()


class _StatusHandler:
    def __init__(self, owner: NavClient, names: dict[ua.NodeId, str]) -> None:
        self._owner = owner
        self._names = names

    def datachange_notification(self, node: Node, val: Any, data: Any) -> None:
        name = self._names.get(node.nodeid)
        if name is not None:
            self._owner._on_status_change(name, val)


class NavClient:
    """Fixed-rate whole-command sender with status subscription and reconnect."""

    def __init__(
        self,
        endpoint: str,
        pki_dir: str | Path,
        user: str,
        password: str,
        rate_hz: float = 50.0,
        *,
        app: str = "nav",
        on_status: Callable[[str, Any], None] | None = None,
        on_sent: Callable[[int, float], None] | None = None,
        backoff_initial_s: float = 0.2,
        backoff_max_s: float = 5.0,
        timeout_s: float | None = None,
        subscribe_status: bool = True,
        status_rescan_s: float = 2.0,
    ) -> None:
        if not rate_hz > 0:
            raise ValueError(f"rate_hz must be > 0, got {rate_hz}")
        self.endpoint = endpoint
        self.pki_dir = Path(pki_dir)
        self.user = user
        self._password = password
        self.period_s = 1.0 / rate_hz
        self.app = app
        self.on_status = on_status
        self.on_sent = on_sent
        self.backoff_initial_s = backoff_initial_s
        self.backoff_max_s = backoff_max_s
        self.timeout_s = _request_timeout_s(timeout_s)
        self.subscribe_status = subscribe_status
        self.status_rescan_s = status_rescan_s

        self._linear = 0.0
        self._angular = 0.0
        self._drum = False
        self.sequence = 0  # of the last command sent; strictly increasing
        self.status: dict[str, Any] = {}
        self.stats = {
            "connects": 0,
            "link_losses": 0,
            "commands_ok": 0,
            "commands_refused": 0,
            "late_cycles": 0,
        }
        self.last_result: ua.CallMethodResult | None = None
        self.last_error: str = ""
        # The connected asyncua Client (None between connections): navigation's job
        # (nav/job.py) calls the PLC's job methods over the same session.
        self.client: Client | None = None
        self._connected = asyncio.Event()
        self._stop = asyncio.Event()
        self._status_events: list[asyncio.Event] = []
        self._task: asyncio.Task[None] | None = None

    # ---------------------------------------------------------------- API
    def set_command(
        self, linear_mps: float, angular_radps: float, drum_request: bool = False
    ) -> None:
        """The command the next calls carry (the PLC checks and limits it again)."""
        self._linear = float(linear_mps)
        self._angular = float(angular_radps)
        self._drum = bool(drum_request)

    @property
    def connected(self) -> bool:
        return self._connected.is_set()

    def start(self) -> asyncio.Task[None]:
        """Run in the background on the current loop; `stop()` ends it."""
        if self._task is None or self._task.done():
            self._stop.clear()
            self._task = asyncio.create_task(self.run(), name="nav-client")
        return self._task

    async def stop(self) -> None:
        self._stop.set()
        if self._task is not None:
            try:
                await asyncio.wait_for(self._task, 5.0)
            except (TimeoutError, asyncio.CancelledError):
                self._task.cancel()
            self._task = None

    async def wait_connected(self, timeout_s: float = 10.0) -> bool:
        """Connected within ``timeout_s`` (times the emulated VM's start-up scale)."""
        try:
            await asyncio.wait_for(self._connected.wait(), timeout_s * startup_scale())
        except TimeoutError:
            return False
        return True

    async def wait_status(
        self, name: str, predicate: Callable[[Any], bool], timeout_s: float = 5.0
    ) -> bool:
        """Wait until Status/<name> satisfies ``predicate`` (from the subscription),
        at most ``timeout_s`` times the emulated VM's start-up scale."""
        deadline = time.monotonic() + timeout_s * startup_scale()
        while True:
            if name in self.status and predicate(self.status[name]):
                return True
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return False
            ev = asyncio.Event()
            self._status_events.append(ev)
            try:
                await asyncio.wait_for(ev.wait(), min(remaining, 0.5))
            except TimeoutError:
                pass
            finally:
                if ev in self._status_events:
                    self._status_events.remove(ev)

    # ----------------------------------------------------------- the loop
    async def run(self) -> None:
        """Connect, command at the fixed rate, reconnect with backoff, until `stop()`."""
        backoff = self.backoff_initial_s
        while not self._stop.is_set():
            client: Client | None = None
            watcher: asyncio.Task[None] | None = None
            try:
                client = await connect_client(
                    self.endpoint, self.pki_dir, self.user, self._password, self.app, self.timeout_s
                )
                nodes = await self._resolve(client)
                if self.subscribe_status:
                    watcher = await self._subscribe(client)
                self.stats["connects"] += 1
                self.client = client
                self._connected.set()
                backoff = self.backoff_initial_s
                _log.info("nav connected to %s", self.endpoint)
                await self._command_loop(client, *nodes)
            except NavClientError:
                raise
            except _LINK_ERRORS as err:
                self.last_error = f"{type(err).__name__}: {err}"
                if self._connected.is_set():
                    self.stats["link_losses"] += 1
                    _log.warning("nav link lost (%s); reconnecting", self.last_error)
            finally:
                self._connected.clear()
                self.client = None
                if watcher is not None:
                    watcher.cancel()
                    with contextlib.suppress(asyncio.CancelledError, *_LINK_ERRORS):
                        await watcher
                if client is not None:
                    await self._close(client)
            if self._stop.is_set():
                break
            delay = backoff * (1.0 + 0.2 * random.random())
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._stop.wait(), delay)
            backoff = min(backoff * 2.0, self.backoff_max_s)

    async def _resolve(self, client: Client) -> tuple[ua.NodeId, ua.NodeId]:
        """(Command object, its SetCommand method)."""
        command = await turner_node(client, COMMAND)
        ns = await client.get_namespace_index(NAMESPACE_URI)
        method = await command.get_child(f"{ns}:{SET_COMMAND}")
        return command.nodeid, method.nodeid

    async def _status_variables(self, client: Client) -> dict[ua.NodeId, str]:
        """Every variable under Status, named by its path ("cycle.jitter_p99_s")."""
        names: dict[ua.NodeId, str] = {}

        async def walk(node: Node, prefix: str) -> None:
            for ref in await node.get_children_descriptions():
                bname = ref.BrowseName.Name
                if ref.NodeClass == ua.NodeClass.Variable:
                    if ref.BrowseName.NamespaceIndex != 0:  # not EURange, EngineeringUnits...
                        names[ref.NodeId] = prefix + bname
                elif ref.NodeClass == ua.NodeClass.Object:
                    await walk(client.get_node(ref.NodeId), f"{prefix}{bname}.")

        await walk(await turner_node(client, STATUS), "")
        return names

    async def _subscribe(self, client: Client) -> asyncio.Task[None]:
        """Subscribe to all Status variables; a watcher adds ones the PLC creates later."""
        names = await self._status_variables(client)
        sub = await client.create_subscription(100, _StatusHandler(self, names))
        await sub.subscribe_data_change([client.get_node(n) for n in names])

        async def watch() -> None:
            while True:
                await asyncio.sleep(self.status_rescan_s)
                found = await self._status_variables(client)
                new = {n: k for n, k in found.items() if n not in names}
                if new:
                    names.update(new)
                    await sub.subscribe_data_change([client.get_node(n) for n in new])

        return asyncio.create_task(watch(), name="nav-status-watch")

    def _on_status_change(self, name: str, value: Any) -> None:
        self.status[name] = value
        for ev in self._status_events:
            ev.set()
        if self.on_status is not None:
            try:
                self.on_status(name, value)
            except Exception:
                _log.exception("on_status callback failed")

    async def _command_loop(self, client: Client, command: ua.NodeId, method: ua.NodeId) -> None:
        loop = asyncio.get_running_loop()
        deadline = loop.time()
        while not self._stop.is_set():
            self.sequence = min(self.sequence + 1, SEQUENCE_MAX)
            request = ua.CallMethodRequest(
                ObjectId=command,
                MethodId=method,
                InputArguments=[
                    ua.Variant(self._linear, ua.VariantType.Double),
                    ua.Variant(self._angular, ua.VariantType.Double),
                    ua.Variant(self._drum, ua.VariantType.Boolean),
                    ua.Variant(self.sequence, ua.VariantType.UInt64),
                ],
            )
            sent = time.monotonic()
            results = await asyncio.wait_for(client.uaclient.call([request]), self.timeout_s)
            if self.on_sent is not None:
                self.on_sent(self.sequence, sent)
            result = results[0]
            self.last_result = result
            if result.StatusCode.is_good():
                self.stats["commands_ok"] += 1
            else:
                self.stats["commands_refused"] += 1
                if self.stats["commands_refused"] <= 3:
                    _log.warning(
                        "PLC refused command %s: %s %s",
                        (self._linear, self._angular, self._drum, self.sequence),
                        result.StatusCode.name,
                        [r.name for r in result.InputArgumentResults or []],
                    )
            deadline += self.period_s
            delay = deadline - loop.time()
            if delay < -self.period_s:  # far behind: do not burst to catch up
                self.stats["late_cycles"] += 1
                deadline = loop.time()
                delay = 0.0
            if delay > 0:
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(self._stop.wait(), delay)

    @staticmethod
    async def _close(client: Client) -> None:
        try:
            await asyncio.wait_for(client.disconnect(), 2.0)
        except Exception:  # the link is gone anyway
            with contextlib.suppress(Exception):
                client.disconnect_socket()
