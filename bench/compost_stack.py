"""Processes and links of the compost data chain on the bench and in tests:
the plant server as a real `turner server` process, turner registration, and
a loopback relay that can take the uplink's link down and up again.
"""

from __future__ import annotations

import asyncio
import contextlib
import re
import socket
import subprocess
import sys
import threading
from pathlib import Path

from bench.procs import ManagedProcess, spawn
from gateway.opcua_contract import STATUS

_READY = re.compile(r"READY url=(https://\S+)")


def register_turner(database: str, turner_id: str, plant_id: str, token: str | None = None) -> str:
    """`turner server --add-turner`: returns the turner's token."""
    args = [sys.executable, "-m", "turner", "server", "--database", database]
    args += ["--add-turner", turner_id, "--plant", plant_id]
    if token:
        args += ["--token", token]
    out = subprocess.run(args, check=True, capture_output=True, text=True, timeout=120)
    return out.stdout.strip().splitlines()[-1]


def start_server(
    run_dir: Path,
    database: str,
    port: int = 0,
    env: dict[str, str] | None = None,
    name: str = "server",
    windrows: Path | None = None,
    plant_id: str = "plant-1",
    timeout_s: float = 60.0,
) -> tuple[ManagedProcess, str]:
    """Start `turner server` and wait for it to listen; (process, base URL)."""
    import os

    args = ["server", "--database", database, "--port", str(port)]
    args += ["--tls-dir", str(run_dir / "server-tls")]
    if windrows is not None:
        args += ["--windrows", str(windrows), "--plant", plant_id]
    child_env = dict(os.environ)
    child_env.update(env or {})
    proc = spawn(args, run_dir / f"{name}.log", env=child_env, name=name)
    try:
        m = proc.wait_for_line(_READY.pattern, timeout_s)
    except Exception as err:
        proc.kill()
        raise RuntimeError(f"turner server did not start: {err}\n{proc.tail()}") from err
    return proc, m.group(1).rstrip("/")


class LinkSwitch:
    """A loopback TCP relay in front of the plant server: ``down()`` cuts every
    open connection and drops new ones (a dead LTE link), ``up()`` restores it.
    An upstream that does not answer (server killed) drops the connection too."""

    def __init__(self, target_host: str, target_port: int) -> None:
        self.target = (target_host, target_port)
        self.listener = socket.create_server(("127.0.0.1", 0))
        self.port = self.listener.getsockname()[1]
        self.is_up = True
        self.cuts = 0
        self._loop = asyncio.new_event_loop()
        self._transports: list[asyncio.BaseTransport] = []
        self._ready = threading.Event()
        self._thread = threading.Thread(target=self._run, name="link-switch", daemon=True)
        self._thread.start()
        self._ready.wait(5.0)

    def _run(self) -> None:
        asyncio.set_event_loop(self._loop)
        self._loop.run_until_complete(self._serve())

    async def _serve(self) -> None:
        self._server = await asyncio.start_server(self._handle, sock=self.listener)
        self._ready.set()
        with contextlib.suppress(asyncio.CancelledError):
            await self._server.serve_forever()
        tasks = [t for t in asyncio.all_tasks() if t is not asyncio.current_task()]
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)

    async def _handle(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        if not self.is_up:
            writer.transport.abort()
            return
        try:
            up_reader, up_writer = await asyncio.open_connection(*self.target)
        except OSError:
            writer.transport.abort()
            return
        self._transports += [writer.transport, up_writer.transport]

        async def pump(src: asyncio.StreamReader, dst: asyncio.StreamWriter) -> None:
            with contextlib.suppress(Exception):
                while data := await src.read(65536):
                    dst.write(data)
                    await dst.drain()
            with contextlib.suppress(Exception):
                dst.close()

        with contextlib.suppress(asyncio.CancelledError):
            await asyncio.gather(pump(reader, up_writer), pump(up_reader, writer))

    def down(self) -> None:
        def cut() -> None:
            self.is_up = False
            for t in self._transports:
                with contextlib.suppress(Exception):
                    t.abort()
            self._transports.clear()

        self.cuts += 1
        self._loop.call_soon_threadsafe(cut)

    def up(self) -> None:
        self._loop.call_soon_threadsafe(setattr, self, "is_up", True)

    def close(self) -> None:
        self.down()
        self._loop.call_soon_threadsafe(self._server.close)
        self._thread.join(timeout=3.0)


class CompostChain:
    """hub -> PLC (uplink on) -> link switch -> plant server, as real processes.

    ``with CompostChain(run_dir) as chain:``; readings enter through the PLC's
    OPC-UA method (``chain.forwarder()`` gives navigation's forwarder). The
    server can be killed and started again on the same port (``kill_server``,
    ``restart_server``), the link taken down and up (``chain.link``).
    """

    def __init__(
        self,
        run_dir: str | Path,
        database: str | None = None,
        turner_id: str = "turner-1",
        plant_id: str = "plant-1",
        windrows: Path | None = None,
        uplink: dict | None = None,
    ) -> None:
        from bench.procs import ProcessGroup

        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.database = database or f"sqlite:///{(self.run_dir / 'plant.sqlite').resolve()}"
        self.turner_id = turner_id
        self.plant_id = plant_id
        self.windrows = windrows
        self.uplink_extra = dict(uplink or {})
        self.group = ProcessGroup()
        self.procs: dict[str, ManagedProcess] = {}
        self.server_url = ""
        self.server_port = 0
        self.endpoint = ""
        self.pki_dir = self.run_dir / "pki"
        self.link: LinkSwitch | None = None
        self.server_starts = 0

    def __enter__(self) -> CompostChain:
        self.group.__enter__()
        try:
            self.start()
        except BaseException:
            self.group.__exit__(*sys.exc_info())
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
        self.group.__exit__(*exc)

    def start(self) -> None:
        import tomli_w

        from bench.procs import free_port, start_hub
        from bench.stack import ensure_pki

        ensure_pki(self.pki_dir, self.run_dir / "certs.log")
        token = register_turner(self.database, self.turner_id, self.plant_id)
        (self.run_dir / "uplink").mkdir(exist_ok=True)
        token_file = self.run_dir / "uplink" / "token"
        token_file.write_text(token + "\n")
        token_file.chmod(0o600)
        self.start_server()
        assert self.link is None
        self.link = LinkSwitch("127.0.0.1", self.server_port)
        hub, channel = start_hub(self.run_dir / "hub.log", can_log_path=self.run_dir / "bus.log")
        self.group.add(hub)
        self.procs["hub"] = hub
        self.channel = channel
        self.endpoint = f"opc.tcp://127.0.0.1:{free_port()}"
        config = {
            "can": {"interface": "remote", "channel": channel, "log_dir": str(self.run_dir)},
            "opcua": {
                "endpoint": self.endpoint,
                "pki_dir": str(self.pki_dir),
                "users_file": str(self.pki_dir / "users.toml"),
            },
            "uplink": {
                "enabled": True,
                "url": f"https://127.0.0.1:{self.link.port}",
                "turner_id": self.turner_id,
                "token_file": str(token_file),
                "ca_file": str(self.run_dir / "server-tls" / "cert.pem"),
                "queue_path": str(self.run_dir / "uplink" / "queue.sqlite"),
                "batch_max_readings": 200,
                "retry_max_s": 2.0,
                "timeout_s": 5.0,
                **self.uplink_extra,
            },
        }
        self.config_path = self.run_dir / "turner.toml"
        self.config_path.write_text(tomli_w.dumps(config))
        plc = spawn(
            [
                "plc",
                "--config",
                str(self.config_path),
                "--can-log",
                str(self.run_dir / "plc-can.log"),
            ],
            self.run_dir / "plc.log",
            name="plc",
        )
        self.group.add(plc)
        self.procs["plc"] = plc
        try:
            plc.wait_for_line("READY", 60.0)
        except Exception as err:
            raise RuntimeError(f"plc did not start: {err}\n{plc.tail()}") from err

    def start_server(self, env: dict[str, str] | None = None) -> ManagedProcess:
        self.server_starts += 1
        name = f"server-{self.server_starts}"
        proc, url = start_server(
            self.run_dir,
            self.database,
            port=self.server_port,
            env=env,
            name=name,
            windrows=self.windrows,
            plant_id=self.plant_id,
        )
        self.group.add(proc)
        self.procs["server"] = proc
        self.server_url = url
        self.server_port = int(url.rsplit(":", 1)[1])
        return proc

    def kill_server(self) -> None:
        self.procs["server"].kill()

    def stop(self) -> None:
        for name in ("plc", "server", "hub"):
            proc = self.procs.get(name)
            if proc is not None:
                proc.terminate(timeout_s=8.0)
        if self.link is not None:
            self.link.close()

    def password(self, user: str = "navigation") -> str:
        from gateway.certs import PkiLayout
        from gateway.users import read_password

        return read_password(PkiLayout(self.pki_dir).credentials_file(user), user)

    def forwarder(self, **kw: object):  # type: ignore[no-untyped-def]
        from nav.compost import ReadingForwarder

        return ReadingForwarder(self.endpoint, self.pki_dir, "navigation", self.password(), **kw)

    async def read_status(self, *names: str) -> dict[str, object]:
        """Status variables of the PLC (e.g. "Uplink.QueueDepth") over OPC-UA."""
        from nav.client import connect_client, turner_node

        client = await connect_client(
            self.endpoint, self.pki_dir, "viewer", self.password("viewer")
        )
        try:
            out = {}
            for name in names:
                node = await turner_node(client, STATUS, *name.split("."))
                out[name] = await node.read_value()
            return out
        finally:
            await client.disconnect()
