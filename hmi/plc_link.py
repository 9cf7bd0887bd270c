"""The HMI's OPC-UA client of the PLC: the operator's own certificate and user.

One session (the ``hmi`` application certificate, the operator's credentials
from ``credentials/operator.toml``: never navigation's), Basic256Sha256
SignAndEncrypt with the PLC's certificate pinned. It subscribes to every
Status variable and to Turner/Job (50 ms sampling), keeps the latest values
with the time each arrived, and calls the operator's methods (Arm, Disable,
ResetFault, the job's). It reconnects with a backoff after a link loss; the
page shows the link down and the data's age meanwhile.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from asyncua import Client, Node, ua
from asyncua.crypto.security_policies import SecurityPolicyBasic256Sha256

from gateway.certs import PkiLayout
from gateway.opcua_contract import (
    CLIENT_APPS,
    JOB,
    JOB_VARIABLES,
    NAMESPACE_URI,
    OPERATOR_METHODS,
    STATUS,
    TURNER,
)

_log = logging.getLogger(__name__)
SAMPLING_MS = 50  # the subscription's publishing interval: the page's latency budget


class PlcLinkError(RuntimeError):
    """A refused or failed call; the message is for the operator."""


class _Handler:
    def __init__(self, link: PlcLink, names: dict[ua.NodeId, str]) -> None:
        self.link, self.names = link, names

    def datachange_notification(self, node: Node, val: Any, data: Any) -> None:
        name = self.names.get(node.nodeid)
        if name is not None:
            self.link._changed(name, val)


class PlcLink:
    """Connect, subscribe, call; ``values`` holds the latest of each variable."""

    def __init__(
        self,
        endpoint: str,
        pki_dir: str | Path,
        user: str,
        password: str,
        on_change: Callable[[], None] | None = None,
        timeout_s: float = 4.0,
    ) -> None:
        self.endpoint = endpoint
        self.layout = PkiLayout(Path(pki_dir))
        self.user = user
        self._password = password
        self.on_change = on_change
        self.timeout_s = timeout_s
        self.values: dict[str, Any] = {}
        self.changed_s: dict[str, float] = {}
        self.connected = False
        self.last_data_s = 0.0  # the last notification or keep-alive (unix time)
        self.last_error = ""
        self.version = 0
        self._client: Client | None = None
        self._ns = 0
        self._stop = asyncio.Event()

    def _changed(self, name: str, value: Any) -> None:
        now = time.time()
        self.values[name] = value
        self.changed_s[name] = now
        self.last_data_s = now
        self.version += 1
        if self.on_change is not None:
            self.on_change()

    async def _connect(self) -> Client:
        layout = self.layout
        if not layout.pinned_server_cert.is_file():
            raise PlcLinkError(f"no pinned PLC certificate at {layout.pinned_server_cert}")
        client = Client(self.endpoint, timeout=self.timeout_s)
        client.application_uri = CLIENT_APPS["hmi"]
        client.name = client.description = "turner hmi"
        client.session_timeout = 30_000
        await client.set_security(
            SecurityPolicyBasic256Sha256,
            str(layout.client_cert("hmi")),
            str(layout.client_key("hmi")),
            server_certificate=str(layout.pinned_server_cert),
            mode=ua.MessageSecurityMode.SignAndEncrypt,
        )
        client.set_user(self.user)
        client.set_password(self._password)
        await client.connect()
        return client

    async def _variables(self, client: Client, root: Node, prefix: str) -> dict[ua.NodeId, str]:
        names: dict[ua.NodeId, str] = {}

        async def walk(node: Node, pre: str) -> None:
            for ref in await node.get_children_descriptions():
                bname = ref.BrowseName.Name
                if ref.NodeClass == ua.NodeClass.Variable:
                    if ref.BrowseName.NamespaceIndex != 0:
                        names[ref.NodeId] = pre + bname
                elif ref.NodeClass == ua.NodeClass.Object:
                    await walk(client.get_node(ref.NodeId), f"{pre}{bname}.")

        await walk(root, prefix)
        return names

    async def run(self) -> None:
        """Until `stop`: connect, subscribe, keep alive, reconnect with backoff."""
        backoff = 0.5
        while not self._stop.is_set():
            client = None
            try:
                client = await self._connect()
                self._ns = await client.get_namespace_index(NAMESPACE_URI)
                turner = await client.nodes.objects.get_child(f"{self._ns}:{TURNER}")
                status = await turner.get_child(f"{self._ns}:{STATUS}")
                names = await self._variables(client, status, "")
                with contextlib.suppress(ua.UaError):
                    job = await turner.get_child(f"{self._ns}:{JOB}")
                    for var in JOB_VARIABLES:
                        node = await job.get_child(f"{self._ns}:{var}")
                        names[node.nodeid] = f"{JOB}.{var}"
                sub = await client.create_subscription(SAMPLING_MS, _Handler(self, names))
                await sub.subscribe_data_change(
                    [client.get_node(n) for n in names], sampling_interval=SAMPLING_MS
                )
                self._client = client
                self.connected = True
                self.last_error = ""
                backoff = 0.5
                _log.info("hmi connected to %s (%d variables)", self.endpoint, len(names))
                self._changed("_link", True)
                known = set(names)
                rescan = time.monotonic() + 2.0
                while not self._stop.is_set():
                    # Keep-alive: the server's clock, so a silent link shows as stale.
                    await asyncio.wait_for(client.nodes.server_state.read_value(), self.timeout_s)
                    self.last_data_s = time.time()
                    if time.monotonic() > rescan:  # Status variables the PLC added later
                        rescan = time.monotonic() + 5.0
                        found = await self._variables(client, status, "")
                        new = {n: k for n, k in found.items() if n not in known}
                        if new:
                            names.update(new)
                            known.update(new)
                            await sub.subscribe_data_change([client.get_node(n) for n in new])
                    with contextlib.suppress(TimeoutError):
                        await asyncio.wait_for(self._stop.wait(), 0.25)
            except Exception as err:  # noqa: BLE001 - any loss: show it, reconnect
                self.last_error = f"{type(err).__name__}: {err}"
                if self.connected:
                    _log.warning("hmi lost the PLC link: %s", self.last_error)
            finally:
                self.connected = False
                self._client = None
                if client is not None:
                    with contextlib.suppress(Exception):
                        await asyncio.wait_for(client.disconnect(), 2.0)
                self._changed("_link", False)
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._stop.wait(), backoff)
            backoff = min(backoff * 2.0, 5.0)

    def stop(self) -> None:
        self._stop.set()

    async def call(self, method: str, *args: Any, on_job: bool = False) -> list[Any]:
        """Call Turner/<method> (or Turner/Job/<method>): the outputs, or PlcLinkError."""
        client = self._client
        if client is None:
            raise PlcLinkError(f"no link to the PLC ({self.last_error or 'connecting'})")
        ns = self._ns
        path = [f"{ns}:{TURNER}"] + ([f"{ns}:{JOB}"] if on_job else [])
        try:
            obj = await client.nodes.objects.get_child(path)
            result = await obj.call_method(f"{ns}:{method}", *args)
        except ua.UaStatusCodeError as err:
            raise PlcLinkError(f"the PLC refused {method}: {err}") from None
        except (ConnectionError, OSError, TimeoutError, ua.UaError) as err:
            raise PlcLinkError(f"{method}: no answer from the PLC ({err})") from None
        if result is None:
            return []
        return result if isinstance(result, list) else [result]

    async def operator(self, action: str) -> None:
        """Arm, Disable or ResetFault ("arm" / "disable" / "reset")."""
        await self.call(OPERATOR_METHODS[action])
