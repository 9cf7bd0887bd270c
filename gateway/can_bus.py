"""Open the python-can bus the configuration names, the way python-can users expect.

Where the interface and channel come from, highest first:

1. explicit arguments (the command line: ``--can-interface``, ``--can-channel``,
   and any keyword passed here),
2. python-can's in-process ``can.rc`` and the environment (``CAN_INTERFACE``,
   ``CAN_CHANNEL``, ``CAN_BITRATE``, ``CAN_CONFIG`` as JSON),
3. python-can's configuration file, section ``[default]``: ``~/can.conf``,
   ``/etc/can.conf``, ``~/.can``, ``~/.canrc`` on Linux (``can.ini`` on
   Windows; ``can.util.CONFIG_FILES`` has the list),
4. the ``[can]`` section of the turner TOML.

Each key is taken from the highest source that sets it, as python-can itself
does. One exception keeps a half-overridden setting from pairing the wrong
channel with an interface: the TOML's channel is used only when the chosen
interface is the TOML's interface (``CAN_INTERFACE=socketcan`` alone must not
open socketcan on the TOML's ``ws://`` hub address); otherwise the channel is
left to the interface's own default.

The same code serves ``virtual`` (in-process tests), ``remote``
(python-can-remote hub, channel ``ws://127.0.0.1:PORT/``) and ``socketcan``
(``vcan0`` or a real ``can0`` where the kernel has SocketCAN).
"""

from __future__ import annotations

import errno
import logging
import time
from typing import Any

import can
import can.util

from siteconf.config import Can

log = logging.getLogger(__name__)


class CanBusOpenError(RuntimeError):
    """The bus could not be opened; the message names interface and channel."""


def resolve_bus_config(
    can_cfg: Can, interface: str | None = None, channel: str | None = None, **kwargs: Any
) -> dict[str, Any]:
    """The keyword arguments ``open_bus`` hands to ``can.Bus`` (see module doc)."""
    explicit: dict[str, Any] = {k: v for k, v in kwargs.items() if v is not None}
    if interface is not None:
        explicit["interface"] = interface
    if channel is not None:
        explicit["channel"] = channel
    sources = [
        explicit,
        dict(can.rc),
        can.util.load_environment_config(),
        can.util.load_file_config(),
    ]
    merged: dict[str, Any] = {}
    for source in sources:
        source = dict(source)
        if "bustype" in source:  # python-can's legacy name
            source.setdefault("interface", source.pop("bustype"))
        for key, value in source.items():
            if key not in merged and value not in (None, ""):
                merged[key] = can.util.cast_from_string(value) if isinstance(value, str) else value
    if "interface" not in merged:
        merged["interface"] = can_cfg.interface
    if "channel" not in merged and merged["interface"] == can_cfg.interface:
        merged["channel"] = can_cfg.channel
    merged.setdefault("bitrate", can_cfg.bitrate)
    return merged


def open_bus(
    can_cfg: Can, interface: str | None = None, channel: str | None = None, **kwargs: Any
) -> can.BusABC:
    """Open the configured bus; any failure raises ``CanBusOpenError``."""
    config = resolve_bus_config(can_cfg, interface, channel, **kwargs)
    where = f"interface={config.get('interface')!r} channel={config.get('channel')!r}"
    try:
        return can.Bus(**config)
    except Exception as err:  # python-can raises many kinds; name what failed
        # python-can-remote asserts on a bad handshake and raises plain OSError
        # when nothing listens: one clear error for every case.
        raise CanBusOpenError(f"cannot open CAN bus {where}: {type(err).__name__}: {err}") from err


def close_bus(bus: can.BusABC) -> None:
    """Shut the bus down; never raises.

    python-can-remote's client raises from ``shutdown()`` when its hub is
    already gone (BrokenPipeError, then OSError); python-can would then retry
    from ``__del__`` and print the error again at exit. The base class's
    shutdown marks the bus closed whatever the backend did.
    """
    try:
        bus.shutdown()
    except Exception as err:  # noqa: BLE001 - closing a dead bus must not fail
        log.warning("CAN bus shutdown failed (%s: %s); marking it closed", type(err).__name__, err)
        can.BusABC.shutdown(bus)


# SocketCAN errors a node rides out: the interface went down (ENETDOWN; it may come
# up again), the transmit queue is full (ENOBUFS), the device vanished (ENXIO/ENODEV).
TRANSIENT_ERRNOS = frozenset({errno.ENETDOWN, errno.ENOBUFS, errno.ENXIO, errno.ENODEV})


def is_transient(err: BaseException) -> bool:
    """True for a python-can error with one of ``TRANSIENT_ERRNOS``."""
    code = getattr(err, "error_code", None)
    if code is None and isinstance(err.__cause__, OSError):
        code = err.__cause__.errno
    return code in TRANSIENT_ERRNOS


def recv_tolerant(bus: can.BusABC, timeout_s: float) -> can.Message | None:
    """``bus.recv`` that returns None (after waiting ``timeout_s``, at most 50 ms)
    instead of raising on a transient SocketCAN error; anything else raises."""
    try:
        return bus.recv(timeout_s)
    except can.CanError as err:
        if not is_transient(err):
            raise
        time.sleep(min(max(timeout_s, 0.0), 0.05))
        return None
