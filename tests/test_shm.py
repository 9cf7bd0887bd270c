"""The shared-memory record between the scan and the communication process."""

from __future__ import annotations

import os
import struct
import subprocess
import sys
import textwrap

import pytest

from plc.image import OutputImage
from plc.shm import _HEADER, SharedRecord

FMT = "<dddQ"


def test_a_record_written_is_read_back_whole():
    rec = SharedRecord(FMT)
    try:
        assert rec.read() is None  # never written
        rec.write(0.5, -0.1, 1.0, 7)
        assert rec.read() == (0.5, -0.1, 1.0, 7)
        rec.write(0.25, 0.0, 0.0, 8)
        assert rec.read() == (0.25, 0.0, 0.0, 8)
    finally:
        rec.close()


def test_a_writer_stopped_mid_write_leaves_the_last_good_record():
    """A writer frozen with the sequence odd (SIGSTOP mid-write) never blocks
    the reader: it gets the last consistent record and counts a torn read."""
    rec = SharedRecord(FMT)
    try:
        rec.write(0.5, 0.0, 0.0, 1)
        assert rec.read() == (0.5, 0.0, 0.0, 1)
        seq, crc, _ = _HEADER.unpack_from(rec._view, 0)
        _HEADER.pack_into(rec._view, 0, seq + 1, crc, 0)  # odd: "mid-write"
        rec._view[_HEADER.size] ^= 0xFF  # half of a new payload
        assert rec.read() == (0.5, 0.0, 0.0, 1)
        assert rec.torn_reads == 1
    finally:
        rec.close()


@pytest.mark.hazard("H6")
def test_a_corrupt_payload_is_refused_by_its_crc():
    rec = SharedRecord(FMT)
    try:
        rec.write(1.0, 2.0, 3.0, 4)
        assert rec.read() == (1.0, 2.0, 3.0, 4)
        rec._view[_HEADER.size + 3] ^= 0x10  # even sequence, wrong bytes
        assert rec.read() == (1.0, 2.0, 3.0, 4)
        assert rec.torn_reads == 1
    finally:
        rec.close()


def test_no_torn_record_across_processes():
    """A writer in another process publishes records whose four fields are all
    the same number, as fast as it can; every record the reader accepts is
    whole (all fields equal) and the numbers never go back."""
    rec = SharedRecord(FMT)
    writer = textwrap.dedent(
        f"""
        import sys
        from plc.shm import SharedRecord
        rec = SharedRecord.attach({FMT!r}, int(sys.argv[1]))
        for i in range(1, 200001):
            rec.write(float(i), float(i), float(i), i)
        """
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", writer, str(rec.fd)],
        pass_fds=(rec.fd,),
        cwd=os.path.dirname(os.path.dirname(__file__)),
    )
    try:
        last = 0
        accepted = 0
        while proc.poll() is None or accepted == 0:
            got = rec.read()
            if got is None:
                continue
            a, b, c, n = got
            assert a == b == c == float(n), got
            assert n >= last
            last = n
            accepted += 1
        assert proc.wait(timeout=60) == 0
        assert rec.read()[3] == 200000
        assert accepted > 100
    finally:
        proc.kill()
        rec.close()


def test_attach_refuses_a_too_small_memory():
    rec = SharedRecord("<d")
    try:
        try:
            SharedRecord.attach(FMT, rec.fd)
        except ValueError as err:
            assert "needs" in str(err)
        else:
            raise AssertionError("attach accepted a record too small for its format")
    finally:
        rec.close()


@pytest.mark.hazard("H6", "H15")
def test_the_communication_side_cannot_shrink_grow_or_write_the_scans_records():
    """Freedom from interference: whatever the communication process does with the
    descriptors it holds, the scan's records keep their size (a shrunk memfd makes
    the scan's next read a SIGBUS: no clean disable, the FAULT latch lost) and the
    scan's own records (output, status) stay the scan's to write. A child process
    holding the communication side's descriptors tries to ftruncate each (also
    through a read-write reopen of /proc/self/fd), to write into and to map them
    writable: every attempt is refused, and the scan reads on."""
    from gateway.comm_image import ScanSide

    scan = ScanSide()
    fds = scan.fds
    hostile = textwrap.dedent(
        """
        import errno, mmap, os, sys
        refused = []
        for i, fd in enumerate(int(x) for x in sys.argv[1:]):
            for size in (0, 1 << 20):
                try:
                    os.ftruncate(fd, size)
                    refused.append(f"{i}:ftruncate({size}) allowed")
                except OSError as err:
                    refused.append(f"{i}:ftruncate {errno.errorcode[err.errno]}")
                try:
                    rw = os.open(f"/proc/self/fd/{fd}", os.O_RDWR)
                except OSError as err:
                    refused.append(f"{i}:reopen {errno.errorcode[err.errno]}")
                    continue
                try:
                    os.ftruncate(rw, size)
                    refused.append(f"{i}:ftruncate rw({size}) allowed")
                except OSError as err:
                    refused.append(f"{i}:ftruncate rw {errno.errorcode[err.errno]}")
                if i > 0:  # the scan's own records: no write, no writable map
                    try:
                        os.pwrite(rw, b"x", 0)
                        refused.append(f"{i}:write allowed")
                    except OSError as err:
                        refused.append(f"{i}:write {errno.errorcode[err.errno]}")
                    try:
                        mmap.mmap(rw, 16)
                        refused.append(f"{i}:map allowed")
                    except OSError as err:
                        refused.append(f"{i}:map {errno.errorcode[err.errno]}")
                    except ValueError:  # the size changed under it
                        refused.append(f"{i}:map failed, size changed")
                os.close(rw)
        print("\\n".join(refused))
        """
    )
    try:
        scan.publish(OutputImage(), 1.0)
        proc = subprocess.run(
            [sys.executable, "-c", hostile, *map(str, fds)],
            pass_fds=fds,
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert proc.returncode == 0, proc.stderr
        allowed = [ln for ln in proc.stdout.splitlines() if "allowed" in ln]
        assert not allowed, proc.stdout
        for rec in (scan.command, scan.output, scan.status):
            assert os.fstat(rec.fd).st_size == rec._size
        assert scan.output.read()[0] == 1.0  # the scan reads on (no SIGBUS)
    finally:
        scan.close()


@pytest.mark.hazard("H15")
def test_attach_refuses_an_unsealed_or_wrong_size_memory():
    """A descriptor that any holder could still shrink is refused with a clear
    error, as is one of another size than the record's."""
    fd = os.memfd_create("unsealed", os.MFD_CLOEXEC)
    os.ftruncate(fd, _HEADER.size + struct.calcsize(FMT))
    try:
        with pytest.raises(ValueError, match="not sealed"):
            SharedRecord.attach(FMT, fd)
    finally:
        os.close(fd)
    big = SharedRecord("<dddQd")
    try:
        with pytest.raises(ValueError, match="bytes"):
            SharedRecord.attach(FMT, os.dup(big.fd))
    finally:
        big.close()


def test_a_read_only_attachment_cannot_write():
    """The communication process maps the scan's records read-only: a write is a
    clear error, not a changed record."""
    rec = SharedRecord(FMT)
    try:
        rec.write(1.0, 2.0, 3.0, 4)
        reader = SharedRecord.attach(FMT, rec.readonly_fd(), writable=False)
        assert reader.read() == (1.0, 2.0, 3.0, 4)
        with pytest.raises(PermissionError):
            reader.write(0.0, 0.0, 0.0, 5)
        assert rec.read() == (1.0, 2.0, 3.0, 4)
        reader.close()
    finally:
        rec.close()
