"""Shared-memory records between the scan process and the communication process.

Freedom from interference: the scan must never wait for the network side,
and must never act on half of a command. A ``SharedRecord`` is one
fixed-layout record (a ``struct`` format) in memory that two processes map:
exactly one writer, any number of readers, no lock, no system call.

Layout: ``[seq: u64][crc32: u32][pad: u32][payload]``. The writer makes
``seq`` odd, writes payload and CRC, then makes ``seq`` even again (a
seqlock). A reader copies ``seq``, the payload and ``seq`` again and accepts
the copy only when both ``seq`` are the same even number *and* the CRC
matches: a torn copy (the writer preempted, SIGSTOPped or killed mid-write)
is detected on any CPU, without relying on the store order of x86-64. A
reader that cannot get a consistent copy in ``retries`` attempts returns the
last good one, so it never blocks; the caller judges freshness from a
timestamp inside the payload, which then stops advancing.

The memory is an anonymous ``memfd`` (Linux): nothing in ``/dev/shm`` to
leak when a process is killed. The creator passes ``fd`` (or a read-only
``readonly_fd()``) to the other process (``subprocess.Popen(pass_fds=...)``),
which maps it with ``SharedRecord.attach``.

Sealed before it is shared: a holder of the descriptor that shrank the memfd
would make the creator's next read a SIGBUS (the scan process dead: no clean
disable). Every record is sealed against shrinking and growing, and the seals
themselves are sealed; a record whose creator is its only writer
(``sole_writer``) is also sealed against every *future* write: the creator's
own mapping, made before, stays writable, while no other process can write
it, map it writable or ftruncate it - not even through a read-write reopen of
``/proc/<pid>/fd/<n>`` (a memfd's mode is 0777). ``attach`` refuses a
descriptor without the seals, or of another size than the record.
"""

from __future__ import annotations

import contextlib
import fcntl
import mmap
import os
import struct
import zlib

_HEADER = struct.Struct("<QII")  # seq, crc32 of the payload, padding
F_SEAL_FUTURE_WRITE = 0x0010  # Linux 5.1 (<linux/fcntl.h>); Python 3.11's fcntl lacks it
SIZE_SEALS = fcntl.F_SEAL_SHRINK | fcntl.F_SEAL_GROW | fcntl.F_SEAL_SEAL


class SharedRecord:
    """One record of ``fmt`` (``struct`` syntax, little-endian recommended)."""

    __slots__ = (
        "fd",
        "_map",
        "_view",
        "_payload",
        "_size",
        "_seq",
        "_last",
        "_writable",
        "torn_reads",
    )

    def __init__(
        self,
        fmt: str,
        fd: int | None = None,
        name: str = "turner-record",
        *,
        writable: bool = True,
        sole_writer: bool = False,
    ) -> None:
        """A new sealed record (``fd`` None), or ``fd``'s record mapped here
        (``writable`` False: read-only, e.g. from a read-only descriptor)."""
        self._payload = struct.Struct(fmt)
        self._size = _HEADER.size + self._payload.size
        access = mmap.ACCESS_WRITE if writable else mmap.ACCESS_READ
        if fd is None:
            fd = os.memfd_create(name, os.MFD_CLOEXEC | os.MFD_ALLOW_SEALING)
            os.ftruncate(fd, self._size)
            self._map = mmap.mmap(fd, self._size, access=access)
            seals = SIZE_SEALS | (F_SEAL_FUTURE_WRITE if sole_writer else 0)
            fcntl.fcntl(fd, fcntl.F_ADD_SEALS, seals)  # after our map, before sharing
        else:
            _check_sealed(fd, fmt, self._size)
            self._map = mmap.mmap(fd, self._size, access=access)
        self.fd = fd
        self._writable = writable
        self._view = memoryview(self._map)
        self._seq = _HEADER.unpack_from(self._view, 0)[0]
        self._last: tuple | None = None
        self.torn_reads = 0  # copies refused (writer mid-write, or corrupt)

    @classmethod
    def attach(cls, fmt: str, fd: int, writable: bool = True) -> SharedRecord:
        """Map a record created by another process (``fd`` inherited); ValueError
        for an unsealed descriptor or one of another size."""
        return cls(fmt, fd=fd, writable=writable)

    def readonly_fd(self) -> int:
        """A new read-only descriptor of this record, to pass to a reader."""
        return os.open(f"/proc/self/fd/{self.fd}", os.O_RDONLY | os.O_CLOEXEC)

    # -- writer side -----------------------------------------------------------

    def write(self, *values: object) -> None:
        """Publish a new record (one writer only)."""
        if not self._writable:
            raise PermissionError("this process maps the shared record read-only")
        view = self._view
        seq = self._seq + 1 | 1  # odd: write in progress
        _HEADER.pack_into(view, 0, seq, 0, 0)
        self._payload.pack_into(view, _HEADER.size, *values)
        crc = zlib.crc32(view[_HEADER.size : self._size])
        seq += 1  # even: consistent
        _HEADER.pack_into(view, 0, seq, crc, 0)
        self._seq = seq

    # -- reader side -----------------------------------------------------------

    def read(self, retries: int = 3) -> tuple | None:
        """The latest consistent record, or the last good one (None before the
        first write) when the writer is mid-write for ``retries`` attempts."""
        view, hsize, size, payload = self._view, _HEADER.size, self._size, self._payload
        for _ in range(retries):
            seq1, crc, _pad = _HEADER.unpack_from(view, 0)
            if seq1 == 0:
                return self._last
            if seq1 & 1:
                continue
            data = bytes(view[hsize:size])
            seq2 = _HEADER.unpack_from(view, 0)[0]
            if seq1 == seq2 and zlib.crc32(data) == crc:
                self._last = payload.unpack(data)
                return self._last
        self.torn_reads += 1
        return self._last

    @property
    def sequence(self) -> int:
        """The writer's publish count times two (0: never written)."""
        return _HEADER.unpack_from(self._view, 0)[0]

    def close(self) -> None:
        """Unmap and close the fd (the memory goes when every process closed it)."""
        try:
            self._view.release()
            self._map.close()
        finally:
            with contextlib.suppress(OSError):
                os.close(self.fd)


def _check_sealed(fd: int, fmt: str, size: int) -> None:
    """Refuse a descriptor that a holder could still resize, or of the wrong size."""
    try:
        seals = fcntl.fcntl(fd, fcntl.F_GET_SEALS)
    except OSError as err:
        raise ValueError(f"shared record fd {fd} is not a sealable memfd: {err}") from err
    if seals & SIZE_SEALS != SIZE_SEALS:
        raise ValueError(
            f"shared record fd {fd} is not sealed against shrinking and growing "
            f"(seals {seals:#x}, needs {SIZE_SEALS:#x}): refused"
        )
    held = os.fstat(fd).st_size
    if held != size:
        raise ValueError(f"shared record fd {fd} holds {held} bytes, format {fmt!r} needs {size}")
