"""Where VLP-32C packets come from: a live UDP socket pair, or a PCAP recording.

Both give the same items, ``(received_unix, kind, payload)`` with ``kind``
"data" or "position" (the port it arrived on), so the decoder and everything
after it run one code path for the machine, the bench and a recording on a
desk. ``PcapWriter`` records what a sender puts on the wire as classic pcap
(Ethernet / IPv4 / UDP, as Wireshark or VeloView would capture it), which
velodyne-decoder's own ``read_pcap`` reads back. A recording ending in
``.gz`` is gzip-compressed (read and written transparently).

``UdpPackets`` binds the data and the position port on one host, with a large
receive buffer (a turn is ~150 packets in 0.1 s); ``recv`` drains what is
waiting, up to a timeout. Errors of the socket are the caller's (the reader
thread's end latches the guard's FAULT).
"""

from __future__ import annotations

import contextlib
import gzip
import selectors
import socket
import time
from collections.abc import Iterator
from pathlib import Path

from sensing.velodyne.packets import DATA_PACKET_BYTES, POSITION_PACKET_BYTES

Item = tuple[float, str, bytes]
RECEIVE_BUFFER_BYTES = 4 * 1024 * 1024


class UdpPackets:
    """The sensor's two UDP ports (see the module doc)."""

    def __init__(self, host: str, data_port: int, position_port: int) -> None:
        self._sel = selectors.DefaultSelector()
        self.ports: dict[str, int] = {}
        self._socks: list[socket.socket] = []
        for kind, port in (("data", data_port), ("position", position_port)):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            with contextlib.suppress(OSError):  # the kernel's limit: a smaller one works too
                s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER_BYTES)
            s.bind((host, port))
            s.setblocking(False)
            self._sel.register(s, selectors.EVENT_READ, kind)
            self.ports[kind] = s.getsockname()[1]
            self._socks.append(s)

    def recv(self, timeout_s: float) -> list[Item]:
        """The packets waiting (after up to ``timeout_s`` for the first)."""
        out: list[Item] = []
        for key, _ in self._sel.select(timeout_s):
            sock, kind = key.fileobj, key.data
            for _ in range(2000):  # bounded: the other port gets its turn
                try:
                    payload = sock.recv(2048)  # type: ignore[union-attr]
                except BlockingIOError:
                    break
                out.append((time.time(), kind, payload))
        out.sort(key=lambda it: it[0])
        return out

    def close(self) -> None:
        self._sel.close()
        for s in self._socks:
            s.close()

    def __enter__(self) -> UdpPackets:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _open(path: str | Path, mode: str):
    return gzip.open(path, mode) if str(path).endswith(".gz") else open(path, mode)  # noqa: SIM115


def pcap_packets(
    path: str | Path, data_port: int = 2368, position_port: int = 8308
) -> Iterator[Item]:
    """A recording's UDP payloads in order, with their capture times. The kind
    from the destination port, else from the size (a recording made with other
    ports); other traffic is skipped. A record that does not parse, or is cut
    short of its UDP length, is skipped: a recording cut off by a crash reads
    up to its last whole packet."""
    import dpkt

    with _open(path, "rb") as f:
        reader = dpkt.pcap.Reader(f)
        it = iter(reader)
        while True:
            try:
                ts, buf = next(it)
            except StopIteration:
                return
            except (dpkt.dpkt.NeedData, ValueError, EOFError, OSError):
                return  # the file ends mid-record
            try:
                ip = dpkt.ethernet.Ethernet(buf).data
                udp = ip.data
                if not isinstance(udp, dpkt.udp.UDP):
                    continue
            except (dpkt.dpkt.UnpackError, AttributeError):
                continue
            payload = bytes(udp.data)
            if len(payload) < udp.ulen - 8:
                continue  # the record is cut off (snap length, or the file's end)
            if udp.dport == data_port:
                kind = "data"
            elif udp.dport == position_port:
                kind = "position"
            elif len(payload) == DATA_PACKET_BYTES:
                kind = "data"
            elif len(payload) == POSITION_PACKET_BYTES:
                kind = "position"
            else:
                continue
            yield float(ts), kind, payload


class PcapWriter:
    """UDP payloads into a classic pcap file, as captured on the sensor's link."""

    def __init__(
        self,
        path: str | Path,
        data_port: int = 2368,
        position_port: int = 8308,
        src_ip: str = "192.168.1.201",  # the VLP's factory address
        dst_ip: str = "127.0.0.1",
    ) -> None:
        import dpkt

        self._dpkt = dpkt
        self._f = _open(path, "wb")
        self._w = dpkt.pcap.Writer(self._f, snaplen=65535, linktype=dpkt.pcap.DLT_EN10MB)
        self.ports = {"data": data_port, "position": position_port}
        self._src = socket.inet_aton(src_ip)
        self._dst = socket.inet_aton(dst_ip)
        self.packets = 0

    def write(self, t_unix: float, kind: str, payload: bytes) -> None:
        dpkt = self._dpkt
        port = self.ports[kind]
        udp = dpkt.udp.UDP(sport=port, dport=port, data=payload)
        udp.ulen = len(udp)
        ip = dpkt.ip.IP(src=self._src, dst=self._dst, p=dpkt.ip.IP_PROTO_UDP, ttl=64, data=udp)
        ip.len = len(ip)
        eth = dpkt.ethernet.Ethernet(
            src=b"\x60\x76\x88\x00\x00\x01",  # a Velodyne OUI
            dst=b"\xff\xff\xff\xff\xff\xff",
            type=dpkt.ethernet.ETH_TYPE_IP,
            data=ip,
        )
        self._w.writepkt(bytes(eth), ts=t_unix)
        self.packets += 1

    def close(self) -> None:
        self._f.close()

    def __enter__(self) -> PcapWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
