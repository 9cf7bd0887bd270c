"""The PLC's OPC-UA server (north side), beside the scan cycle, never delaying it.

The server runs its own asyncio loop in a daemon thread. The scan thread
only ever calls `update_inputs` and `publish`, which take a
`threading.Lock` for a few attribute copies and never await: the scan
never waits on the network. The last accepted command and operator
method calls wait in this object until the next scan copies them into the
input image; status snapshots wait here until the server's loop renders
them into the Status variables (20 Hz).

Commands (gateway/opcua_validation.py): only whole, through
``Command/SetCommand(V, omega, drum, sequence)``, only from the session that
holds the command authority (gateway/opcua_authority.py), with a strictly
increasing sequence; every client Write is refused. Arm and ResetFault (and
Disable) are operator acts: the operator role only, never from the
navigation application's certificate. Operator acts, refusals and changes
of authority go to the audit trail (gateway/opcua_audit.py), which the PLC
process prints as EVENT lines and the server raises as OPC UA AuditEvents.

Security (see gateway/opcua_security.py): Basic256Sha256 SignAndEncrypt
only, trusted client certificates only, user name + password (scrypt
hashes, gateway/users.py), no anonymous login.
"""

from __future__ import annotations

import asyncio
import contextlib
import datetime
import errno
import gc
import logging
import threading
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any
from urllib.parse import urlparse

from asyncua import ua
from asyncua.crypto.permission_rules import User, UserRole
from asyncua.server.address_space import AttributeService, MethodService
from asyncua.server.internal_session import SessionState

from dbc.contract import Mode
from gateway.certs import PkiLayout, ensure_server_certificate
from gateway.opcua_audit import AuditLog, AuditRecord
from gateway.opcua_authority import CommandAuthority, Holder
from gateway.opcua_contract import (
    AUTHORITY_FOLDER,
    AUTHORITY_VARIABLES,
    CLIENT_APPS,
    LAST_EVENT,
    OPERATOR_METHODS,
    PRODUCT_URI,
    SERVER_APP_URI,
    SET_COMMAND,
)
from gateway.opcua_machinery import Machinery, build_machinery, import_nodesets
from gateway.opcua_security import (
    CURRENT_CALLER,
    Caller,
    ChannelGuard,
    SecureServer,
    TrustList,
    session_certificate_validator,
)
from gateway.opcua_space import (
    TurnerSpace,
    add_set_command,
    add_status_var,
    build_space,
    coerce,
    status_ranges,
)
from gateway.opcua_validation import (
    REFUSAL_CODES,
    argument_results,
    check_arguments,
    command_fields,
)
from gateway.users import TurnerUser, TurnerUserManager, UsersFileError, UserStore
from plc.config import TurnerConfig
from plc.image import InputImage, OutputImage

_log = logging.getLogger(__name__)

COUNTER_KEYS: tuple[str, ...] = (
    "commands_accepted",
    *(f"refused_{reason}" for reason in REFUSAL_CODES),
    "refused_channel",  # None channel beyond discovery, other policy or mode
    "refused_certificate",  # untrusted or invalid client certificate
    "refused_login",  # wrong user name or password
    "throttled",  # messages delayed: a client above the per-connection rate limit
    "authority_grants",
    "authority_releases",
    "calls_arm",
    "calls_disable",
    "calls_reset",
)
_OK: list[Any] = []  # a method's empty output arguments
_NAV_APP_URI = CLIENT_APPS["nav"]


class GatewayError(RuntimeError):
    """The OPC-UA gateway cannot start (message says what to do)."""


def _session_closed(session: Any) -> bool:
    return getattr(session, "state", None) == SessionState.Closed


class _GuardedAttributeService(AttributeService):
    """Write service that refuses every client write.

    The server's own writes (internal session, Admin role) pass untouched.
    Commands arrive whole through SetCommand; the Command variables only
    mirror the last accepted command, so a Write to them (a heartbeat-only
    write, one velocity alone) is refused with BadNotWritable, counted and
    audited like any refused command.
    """

    def __init__(self, aspace: Any, gateway: OpcUaGateway, space: TurnerSpace) -> None:
        super().__init__(aspace)
        self._gw = gateway
        self._command_nodes = frozenset(space.command)

    async def write(
        self,
        params: ua.WriteParameters,
        user: User = User(role=UserRole.Admin),  # noqa: B008
    ) -> list[ua.StatusCode]:
        if not isinstance(user, TurnerUser) and user.role == UserRole.Admin:
            return await super().write(params, user)
        value = ua.AttributeIds.Value
        reasons = [
            "command_write"
            if wv.NodeId in self._command_nodes and wv.AttributeId == value
            else "not_writable"
            for wv in params.NodesToWrite
        ]
        self._gw._refused_write(reasons)
        return [ua.StatusCode(REFUSAL_CODES[r]) for r in reasons]


class _CheckedMethodService(MethodService):
    """Call service that answers a method called on an object it is not a
    component of with BadMethodInvalid (OPC 10000-4 5.11.2), before any callback
    runs: asyncua 2.1 calls the method whatever ObjectId names, so SetCommand
    called on Turner instead of Command would otherwise be accepted."""

    _component = ua.NodeId(ua.ObjectIds.HasComponent)

    async def _call(self, method: ua.CallMethodRequest) -> ua.CallMethodResult:
        aspace = self._aspace
        if method.ObjectId in aspace and method.MethodId in aspace:
            refs = aspace[method.ObjectId].references
            if not any(
                r.IsForward and r.ReferenceTypeId == self._component and r.NodeId == method.MethodId
                for r in refs
            ):
                n = len(method.InputArguments or [])
                return ua.CallMethodResult(
                    StatusCode=ua.StatusCode(ua.StatusCodes.BadMethodInvalid),
                    InputArgumentResults=[ua.StatusCode() for _ in range(n)],
                )
        return await super()._call(method)


class OpcUaGateway:
    """OPC-UA server of the PLC; the scan thread's side is O(1) and lock-only."""

    publish_period_s = 0.05
    client_rate_per_s = 250.0  # messages per connection (token bucket), see ChannelGuard
    client_burst = 100.0

    def __init__(self, config: TurnerConfig, clock: Callable[[], float] = time.monotonic) -> None:
        self._config = config
        self._clock = clock
        ua_log = logging.getLogger("asyncua")
        if ua_log.level == logging.NOTSET:
            # asyncua logs every request at INFO: at 50 Hz that floods the log and costs
            # the scan GIL time. Set the "asyncua" logger's level to see them anyway.
            ua_log.setLevel(logging.WARNING)
        url = urlparse(config.opcua.endpoint)
        if url.scheme != "opc.tcp" or not url.hostname:
            raise GatewayError(
                f"opcua.endpoint: {config.opcua.endpoint!r} is not an opc.tcp://host:port URL"
            )
        try:
            self._port = url.port if url.port is not None else 4840
        except ValueError:
            raise GatewayError(f"opcua.endpoint: bad port in {config.opcua.endpoint!r}") from None
        self._host = url.hostname
        self._layout = PkiLayout(Path(config.opcua.pki_dir))
        self._users_file = Path(config.opcua.users_file)
        self._fields = command_fields(config.limits.drum_off)

        self._lock = threading.Lock()
        # Latest accepted command (server thread writes, scan thread reads).
        self._linear = 0.0
        self._angular = 0.0
        self._drum = False
        self._sequence = 0
        self._accepted_s: float | None = None
        self._grant = 0  # the current holder's grant number, 0: nobody holds the authority
        # Pending operator pulses.
        self._pulse = {"arm": False, "disable": False, "reset": False}
        # Latest status snapshot (scan thread writes, server thread reads).
        self._out_snapshot: tuple[Any, ...] | None = None
        self._status_snapshot: dict[str, Any] = {}
        self._snapshot_seq = 0
        self._mode = Mode.STOCK  # last published (the program starts in STOCK)
        self._counters = dict.fromkeys(COUNTER_KEYS, 0)
        self.audit = AuditLog()
        self._authority = CommandAuthority(
            config.watchdog.heartbeat_timeout_s, listener=self._authority_changed
        )

        self._thread: threading.Thread | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stopping: asyncio.Event | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._space: TurnerSpace | None = None
        self._server: SecureServer | None = None
        # Extra address-space parts (e.g. gateway/opcua_compost.py), added at start.
        self.extensions: list[Callable[[SecureServer, TurnerSpace], Any]] = []
        self._method_ids: dict[str, ua.NodeId] = {}
        self._machinery: Machinery | None = None
        self.nodeset_import_s = 0.0  # start-up cost of the Machinery information model
        self._audit_events: dict[str, Any] = {}
        self._mirrored: tuple[Any, ...] | None = None
        # Called (loop thread) after every accepted command, operator act and change of
        # authority: the communication process hands them on at once (comm_image.py).
        self.on_input: Callable[[], None] | None = None

    # ----------------------------------------------------------- scan side
    def update_inputs(self, image: InputImage) -> None:
        """Copy the last accepted command, the authority's grant and one-scan operator
        pulses into the image."""
        nav = image.nav
        op = image.operator
        pulse = self._pulse
        with self._lock:
            nav.linear_mps = self._linear
            nav.angular_radps = self._angular
            nav.drum_request = self._drum
            nav.sequence = self._sequence
            nav.accepted_s = self._accepted_s
            nav.authority = self._grant
            op.arm = pulse["arm"]
            op.disable = pulse["disable"]
            op.reset = pulse["reset"]
            pulse["arm"] = pulse["disable"] = pulse["reset"] = False

    def publish(self, out: OutputImage, status: Mapping[str, float | int | str | bool]) -> None:
        """Store a snapshot for the server's loop; returns at once."""
        snap = (out.mode, out.faults, out.last_event, *out.drive_values())
        copied = dict(status)
        with self._lock:
            self._out_snapshot = snap
            self._status_snapshot = copied
            self._snapshot_seq += 1
            self._mode = out.mode

    # ------------------------------------------------------- control side
    @property
    def counters(self) -> dict[str, int]:
        with self._lock:
            return dict(self._counters)

    @property
    def config(self) -> TurnerConfig:
        return self._config

    @property
    def authority(self) -> dict[str, Any] | None:
        """Who holds the command authority (None: nobody); as Status shows it."""
        holder = self._authority.holder
        if holder is None:
            return None
        c = holder.caller
        return {
            "grant": holder.grant,
            "app_uri": c.app_uri,
            "user": c.user,
            "session": c.session_id,
        }

    def drain_audit(self) -> list[AuditRecord]:
        """Audit records since the last call, for the PLC's event log."""
        return self.audit.drain()

    @property
    def endpoint(self) -> str:
        port = self._port
        if self._server is not None and self._server.bserver is not None:
            port = self._server.bserver.port
        return f"opc.tcp://{self._host}:{port}"

    def disconnect_clients(self) -> int:
        """Close every client connection from the server side (a cut link, for fault
        tests); returns how many were open. Clients may reconnect at once."""
        loop, server = self._loop, self._server
        if loop is None or server is None or loop.is_closed():
            return 0
        transports = list(server.iserver.asyncio_transports)
        for transport in transports:
            loop.call_soon_threadsafe(transport.close)
        return len(transports)

    def start(self, timeout_s: float = 30.0) -> None:
        """Start the server thread; return once it listens (or raise GatewayError).

        About a second on an idle machine, over ten on a loaded 2-core one
        (asyncua builds its standard address space): hence the bound."""
        if self._thread is not None:
            raise GatewayError("OPC-UA gateway already started")
        try:
            store = UserStore.load(self._users_file)
        except UsersFileError as err:
            raise GatewayError(str(err)) from None
        try:
            ensure_server_certificate(self._layout)
        except OSError as err:
            raise GatewayError(
                f"opcua.pki_dir: cannot create the server certificate in {self._layout.root}: "
                f"{err.strerror}"
            ) from None
        trust = TrustList(self._layout.trusted_dir, self._layout.rejected_dir)
        if not len(trust):
            _log.warning(
                "no trusted client certificates in %s: no client can connect (run `turner certs`)",
                self._layout.trusted_dir,
            )
        self._thread = threading.Thread(
            target=self._thread_main, args=(store, trust), name="opcua-gateway", daemon=True
        )
        self._thread.start()
        if not self._ready.wait(timeout_s):
            self.stop()
            raise GatewayError(f"OPC-UA server did not start within {timeout_s} s")
        if self._error is not None:
            err = self._error
            self._thread.join(timeout_s)
            self._thread = None
            if isinstance(err, OSError) and err.errno == errno.EADDRINUSE:
                raise GatewayError(
                    f"opcua.endpoint: {self._host}:{self._port} is already in use "
                    "(another PLC running? choose another port)"
                ) from None
            raise GatewayError(f"OPC-UA server failed to start: {err}") from err

    def stop(self) -> None:
        loop, thread = self._loop, self._thread
        if loop is not None and self._stopping is not None and not loop.is_closed():
            with contextlib.suppress(RuntimeError):
                loop.call_soon_threadsafe(self._stopping.set)
        if thread is not None:
            thread.join(10.0)
        self._thread = None

    # ------------------------------------------------------ server thread
    def _thread_main(self, store: UserStore, trust: TrustList) -> None:
        loop = asyncio.new_event_loop()
        self._loop = loop
        try:
            loop.run_until_complete(self._serve(store, trust))
        except BaseException as err:  # reported to start() or logged
            if not self._ready.is_set():
                self._error = err
            else:
                _log.exception("OPC-UA server stopped with an error")
        finally:
            self._ready.set()
            loop.close()

    def _count(self, key: str) -> None:
        with self._lock:
            self._counters[key] += 1

    def _mode_name(self) -> str:
        return self._mode.name

    def _refused_write(self, reasons: list[str]) -> None:
        """A client Write (every one is refused): counted per item, audited per request."""
        caller = CURRENT_CALLER.get()
        with self._lock:
            for reason in reasons:
                self._counters[f"refused_{reason}"] += 1
        reason = "command_write" if "command_write" in reasons else reasons[0]
        what = (
            "a Write to the Command variables (commands go through SetCommand)"
            if reason == "command_write"
            else "a Write to a read-only node"
        )
        self.audit.refusal(
            self._clock(), self._mode_name(), "Write", reason, f"Write refused: {what}", caller
        )

    def _refuse_call(
        self, caller: Caller | None, reason: str, n_args: int, bad_index: int, detail: str
    ) -> ua.CallMethodResult:
        self._count(f"refused_{reason}")
        self.audit.refusal(
            self._clock(),
            self._mode_name(),
            SET_COMMAND,
            reason,
            f"{SET_COMMAND} refused ({reason}): {detail}",
            caller,
        )
        return ua.CallMethodResult(
            StatusCode=ua.StatusCode(REFUSAL_CODES[reason]),
            InputArgumentResults=argument_results(n_args, bad_index, reason),
        )

    async def _set_command(self, parent: ua.NodeId, *args: Any) -> Any:
        """Command/SetCommand: the whole command, from the authority's session only.

        Checked in this order: the role, the arguments (together), the authority
        (held by another session; free but the PLC not in STOCK), the sequence."""
        caller = CURRENT_CALLER.get()
        if caller is None or caller.role != "navigation":
            role = caller.role if caller is not None else "none"
            return self._refuse_call(caller, "access", len(args), -1, f"role {role or 'none'}")
        check = check_arguments(self._fields, args)
        if check.reason is not None:
            if check.bad_index >= 0:
                detail = f"{self._fields[check.bad_index].browse_name}: {check.reason}"
            else:
                detail = f"{len(args)} arguments, SetCommand takes {len(self._fields)}"
            return self._refuse_call(caller, check.reason, len(args), check.bad_index, detail)
        now = self._clock()
        authority = self._authority
        authority.expire(now, _session_closed)
        holder = authority.locked_for(caller)
        if holder is not None:
            return self._refuse_call(
                caller,
                "locked",
                len(args),
                -1,
                f"the command authority is held by {holder.caller.app_uri or '-'} "
                f"session {holder.caller.session_id}",
            )
        linear, angular, drum, sequence = check.values
        mode = self._mode  # one attribute read; the scan thread replaces it whole
        reason = authority.admit(caller, sequence, now, takeover_allowed=mode is Mode.STOCK)  # type: ignore[arg-type]
        if reason == "takeover":
            return self._refuse_call(
                caller,
                reason,
                len(args),
                -1,
                f"nobody holds the command authority and the PLC is in {mode.name}: "
                "taking it needs the PLC back in STOCK",
            )
        if reason is not None:
            last = authority.holder.last_sequence if authority.holder else "-"
            return self._refuse_call(
                caller, reason, len(args), 3, f"Sequence {sequence} not above {last}"
            )
        grant = authority.holder.grant  # type: ignore[union-attr]
        with self._lock:
            self._linear = linear  # type: ignore[assignment]
            self._angular = angular  # type: ignore[assignment]
            self._drum = drum  # type: ignore[assignment]
            self._sequence = sequence  # type: ignore[assignment]
            self._accepted_s = now
            self._grant = grant
            self._counters["commands_accepted"] += 1
        self._input_changed()
        return _OK

    def _input_changed(self) -> None:
        hook = self.on_input
        if hook is not None:
            hook()

    def _authority_changed(self, kind: str, holder: Holder, why: str) -> None:
        with self._lock:
            if kind == "granted":
                self._grant = holder.grant
                self._counters["authority_grants"] += 1
            else:
                self._grant = 0
                self._counters["authority_releases"] += 1
        self.audit.record(
            self._clock(),
            self._mode_name(),
            "Authority",
            True,
            f"command authority {kind} (grant {holder.grant}): {why}",
            holder.caller,
        )
        _log.info("command authority %s (grant %d): %s", kind, holder.grant, why)
        self._input_changed()

    def _connection_closed(self, session: Any) -> None:
        """A client connection ended: its session can send no command any more."""
        self._authority.release("connection closed", session)

    def _method(self, pulse: str) -> Callable[..., Any]:
        name = OPERATOR_METHODS[pulse]

        async def call(parent: ua.NodeId, *args: Any) -> Any:
            caller = CURRENT_CALLER.get()
            refusal = ""
            if caller is None or caller.role != "operator":
                refusal = f"role {caller.role if caller is not None else 'none'}"
            elif caller.app_uri == _NAV_APP_URI:
                refusal = "from the navigation application's certificate"
            if refusal:
                self._count("refused_method")
                self.audit.refusal(
                    self._clock(),
                    self._mode_name(),
                    name,
                    "method",
                    f"operator {name} refused: {refusal}",
                    caller,
                )
                return ua.StatusCode(ua.StatusCodes.BadUserAccessDenied)
            with self._lock:
                self._pulse[pulse] = True
                self._counters[f"calls_{pulse}"] += 1
            self._input_changed()
            self.audit.record(
                self._clock(), self._mode_name(), name, True, f"operator {name}", caller
            )
            _log.info("operator %s called %s", caller.user, name)  # type: ignore[union-attr]
            return _OK

        return call

    async def _serve(self, store: UserStore, trust: TrustList) -> None:
        guard = ChannelGuard(
            trust,
            self._count,
            self.client_rate_per_s,
            self.client_burst,
            on_close=self._connection_closed,
        )
        server = SecureServer(
            guard, user_manager=TurnerUserManager(store, lambda: self._count("refused_login"))
        )
        await server.init()
        server.set_endpoint(f"opc.tcp://{self._host}:{self._port}")
        server.set_server_name("turner PLC")
        server.product_uri = PRODUCT_URI
        server.manufacturer_name = "turner"
        await server.set_application_uri(SERVER_APP_URI)
        server.set_security_policy([ua.SecurityPolicyType.Basic256Sha256_SignAndEncrypt])
        server.set_identity_tokens([ua.UserNameIdentityToken])
        server.allow_remote_admin(False)
        await server.load_certificate(str(self._layout.server_cert))
        await server.load_private_key(str(self._layout.server_key))
        server.set_certificate_validator(session_certificate_validator(trust, self._count))
        server.iserver.max_connections = 16
        server.iserver.max_pending_activation_seconds = 5.0
        server.iserver.max_pending_messages_per_connection = 100

        space = await build_space(server, self._fields, status_ranges(self._config))
        # The Machinery information model (OPC 40001-1 on DI) and the machine in it.
        self.nodeset_import_s = await import_nodesets(server)
        self._machinery, shown = await build_machinery(
            server, space.ns, space.turner, self._config.identification
        )
        _log.info("Machinery: %s (nodesets imported in %.2f s)", shown, self.nodeset_import_s)
        for extension in self.extensions:
            await extension(server, space)
        self._method_ids[SET_COMMAND] = await add_set_command(
            space, self._fields, self._set_command
        )
        for pulse, name in OPERATOR_METHODS.items():
            node = await space.turner.add_method(
                ua.NodeId(f"Turner.{name}", space.ns),
                ua.QualifiedName(name, space.ns),
                self._method(pulse),
                [],
                [],
            )
            self._method_ids[name] = node.nodeid
        self._audit_events = {
            "method": await server.get_event_generator(ua.ObjectIds.AuditUpdateMethodEventType),
            "other": await server.get_event_generator(ua.ObjectIds.AuditEventType),
        }
        for gen in self._audit_events.values():
            # asyncua 2.1's generated AuditEventType declares ActionTimeStamp's type as the
            # NodeId of UtcTime, which it cannot encode; it is a DateTime.
            types = gen.event.data_types
            if types.get("ActionTimeStamp") == ua.NodeId(ua.ObjectIds.UtcTime):
                types["ActionTimeStamp"] = ua.VariantType.DateTime
        server.iserver.attribute_service = _GuardedAttributeService(
            server.iserver.aspace, self, space
        )
        server.iserver.method_service.stop()
        server.iserver.method_service = _CheckedMethodService(server.iserver.aspace)
        self._space = space
        self._stopping = asyncio.Event()
        await server.start()
        self._server = server
        # asyncua's standard address space is ~0.5 M objects: one full collection
        # walks them all for >100 ms with the GIL held, an overrun of the scan.
        # Freeze them into the permanent generation once, at start.
        gc.collect()
        gc.freeze()
        self._ready.set()
        _log.info("OPC-UA server listening on %s", self.endpoint)
        try:
            await self._publish_loop(server, space)
        finally:
            # asyncua's stop waits for its 1 s clock-update loop to wake; end it now.
            task = getattr(server.iserver, "time_task", None)
            if task is not None:
                task.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await task
                server.iserver.time_task = None
            await server.stop()

    async def _publish_loop(self, server: SecureServer, space: TurnerSpace) -> None:
        assert self._stopping is not None
        last_seq = -1
        while not self._stopping.is_set():
            try:
                await asyncio.wait_for(self._stopping.wait(), self.publish_period_s)
                break
            except TimeoutError:
                pass
            now = self._clock()
            self._authority.expire(now, _session_closed)
            self.audit.flush(now)
            await self._raise_audit_events()
            with self._lock:
                seq = self._snapshot_seq
                out = self._out_snapshot
                status = self._status_snapshot
                counters = dict(self._counters)
                command = (self._linear, self._angular, self._drum, self._sequence)
            values: dict[str, Any] = {f"OpcUa.{k}": v for k, v in counters.items()}
            holder = self._authority.holder
            caller = holder.caller if holder is not None else None
            shown = (
                caller.app_uri if caller else "",
                caller.user if caller else "",
                caller.session_id if caller else "",
                holder.grant if holder else 0,
                holder is not None,
            )
            for name, value in zip(AUTHORITY_VARIABLES, shown, strict=True):
                values[f"{AUTHORITY_FOLDER}.{name}"] = value
            if seq != last_seq and out is not None:
                last_seq = seq
                values.update(status)
                # The host holds the last event (gateway/comm_image.py EventHold); a host
                # that does not gets the image's, held here until the next one.
                event = str(out[2])
                if event and LAST_EVENT not in status:
                    values[LAST_EVENT] = event
                # The image's own variables win over host keys of the same name.
                mode = out[0]
                values.update(
                    Mode=getattr(mode, "name", str(mode)),
                    ModeCode=int(mode),
                    Faults=sorted(str(f) for f in out[1]),
                    TransmitDriveCommand=bool(out[3]),
                    RemoteRequest=bool(out[4]),
                    LeftTrackSetpoint=float(out[5]),
                    RightTrackSetpoint=float(out[6]),
                    DrumSetpoint=float(out[7]),
                    LinearSetpoint=float(out[8]),
                    AngularSetpoint=float(out[9]),
                )
            try:
                await self._render(server, space, values)
                await self._mirror_command(server, space, command)
                if self._machinery is not None and out is not None:
                    await self._machinery.show(server, out[0])
            except Exception:  # a bad status value must not stop the server
                _log.exception("rendering the status failed")

    async def _mirror_command(
        self, server: SecureServer, space: TurnerSpace, command: tuple[Any, ...]
    ) -> None:
        """The Command variables show the last accepted command (at the status rate)."""
        if command == self._mirrored:
            return
        self._mirrored = command
        now = datetime.datetime.now(datetime.UTC)
        for spec, value in zip(self._fields, command, strict=True):
            dv = ua.DataValue(
                ua.Variant(value, spec.variant), SourceTimestamp=now, ServerTimestamp=now
            )
            await server.write_attribute_value(space.command_ids[spec.field], dv)

    async def _raise_audit_events(self) -> None:
        """The audit trail as OPC UA AuditEvents on the Server object."""
        records = self.audit.drain_events()
        if not records or not self._audit_events:
            return
        for rec in records:
            try:
                await self._raise_audit_event(rec)
            except Exception:  # an event nobody reads must not stop the server
                _log.exception("raising an audit event failed")

    async def _raise_audit_event(self, rec: AuditRecord) -> None:
        method_id = self._method_ids.get(rec.action)
        gen = self._audit_events["method" if method_id is not None else "other"]
        ev = gen.event
        ev.ActionTimeStamp = datetime.datetime.now(datetime.UTC)
        ev.Status = rec.ok
        ev.ServerId = SERVER_APP_URI
        ev.ClientAuditEntryId = ""
        ev.ClientUserId = rec.user
        ev.ClientApplicationUri = rec.app_uri
        ev.Severity = 200 if rec.ok else 600
        if method_id is not None:
            ev.MethodId = method_id
            code = REFUSAL_CODES.get(rec.reason, ua.StatusCodes.Good) if not rec.ok else 0
            ev.StatusCodeId = ua.StatusCode(code)
        await gen.trigger(message=rec.line())

    async def _render(
        self, server: SecureServer, space: TurnerSpace, values: dict[str, Any]
    ) -> None:
        now = datetime.datetime.now(datetime.UTC)
        for key, value in values.items():
            var = space.status_vars.get(key)
            if var is None:
                var = await add_status_var(server, space, key, value)
                if var is None:
                    continue
            if isinstance(value, list):
                v: Any = [str(x) for x in value]
            else:
                v = coerce(value, var.vtype)
                if v is None:
                    continue
            if v == var.last:
                continue
            var.last = v
            dv = ua.DataValue(ua.Variant(v, var.vtype), SourceTimestamp=now, ServerTimestamp=now)
            await server.write_attribute_value(var.nodeid, dv)
