"""The mock vehicle's MAVLink ports: any pymavlink URL, opened with pymavlink, read as raw bytes
(so every malformed byte is seen and counted) and written with bytes packed once for all links.

pymavlink's ``tcpin`` keeps returning b"" once the peer has closed; here that is detected and the
port goes back to listening, so a reconnecting client (e.g. a second MAVProxy) is served again.
"""

from __future__ import annotations

import contextlib
import socket

from companion.core.errors import UserError
from companion.framing import reset_parser
from companion.link import check_url, split_device
from companion.mavlink import mavlink, mavutil

MAX_READS_PER_POLL = 256   # bounded work per poll, whatever arrives
TCP_READ_BYTES = 65536
TCP_TX_LIMIT_BYTES = 1 << 20  # a tcpin client that reads nothing for ~1 MB loses frames
MAX_BATCH_BYTES = 8192  # a corked UDP link sends at least this often (well below a datagram's 64 KB)

class Link:
    """One MAVLink port. ``parser`` is its own pymavlink parser (with its own signing state)."""

    def __init__(self, url: str, sysid: int, compid: int):
        check_url(url, f"--link {url!r}")
        self.url = url
        device, baud = split_device(url, None, f"--link {url!r}")
        try:
            self.conn = mavutil.mavlink_connection(device, baud=baud, source_system=sysid, source_component=compid,
                                                   autoreconnect=False, retries=1)
        except (OSError, ValueError) as e:
            raise UserError(f"--link {url!r}: cannot open: {getattr(e, 'strerror', None) or e}") from None
        except Exception as e:  # noqa: BLE001 - serial.SerialException and friends
            raise UserError(f"--link {url!r}: cannot open: {e}") from None
        self.parser: mavlink.MAVLink = self.conn.mav
        self.parser.robust_parsing = True
        self.is_tcpin = isinstance(self.conn, mavutil.mavtcpin)
        self.is_udp = isinstance(self.conn, mavutil.mavudp)
        self.write_errors = 0
        self._tx = bytearray()  # tcpin: bytes the socket has not taken yet
        self._batch: bytearray | None = None  # UDP, corked: frames written, not yet sent
        self.tx_backlog_max = 0
        self.bytes_in = 0
        self.bytes_out = 0

    def fileno(self) -> int | None:
        fd = getattr(self.conn, "fd", None)
        return fd if isinstance(fd, int) and fd >= 0 else None

    def read_chunks(self) -> list[bytes]:
        """Everything available now, as received chunks (datagrams for UDP). Never blocks."""
        out: list[bytes] = []
        for _ in range(MAX_READS_PER_POLL):
            try:
                data = self._read_one()
            except OSError:
                break
            if not data:
                break
            out.append(bytes(data))
            self.bytes_in += len(data)
        return out

    def _read_one(self) -> bytes:
        if not self.is_tcpin:
            return self.conn.recv() if self.is_udp else self.conn.recv(TCP_READ_BYTES)
        c = self.conn
        if c.port is None:
            try:
                c.port, _ = c.listen.accept()
            except (BlockingIOError, OSError):
                return b""
            c.port.setsockopt(socket.SOL_TCP, socket.TCP_NODELAY, 1)
            c.port.setblocking(False)
            c.fd = c.port.fileno()
            reset_parser(self.parser)  # a new client: no leftovers from the last one
        try:
            data = c.port.recv(TCP_READ_BYTES)
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError:
            data = b""
        if not data:  # the peer closed: listen again
            self._drop_tcp_client()
        return data

    def _drop_tcp_client(self) -> None:
        self._tx = bytearray()
        c = self.conn
        with contextlib.suppress(OSError):
            c.port.close()
        c.port = None
        c.fd = c.listen.fileno()

    def cork(self) -> None:
        """UDP: from now on writes wait for ``flush()`` and go out as one datagram (a lockstep
        tick's frames wake the peer once, not once per frame)."""
        if self.is_udp:
            self._batch = bytearray()

    def flush(self) -> None:
        if self._batch:
            data, self._batch = bytes(self._batch), bytearray()
            self._send(data)

    def write(self, buf: bytes) -> None:
        if self.is_tcpin:
            self._write_tcp(buf)
            return
        if self._batch is not None:
            self._batch += buf
            if len(self._batch) >= MAX_BATCH_BYTES:
                self.flush()
            return
        self._send(buf)

    def _send(self, buf: bytes) -> None:
        try:
            self.conn.write(buf)
            self.bytes_out += len(buf)
        except OSError:
            self.write_errors += 1

    def _write_tcp(self, buf: bytes) -> None:
        """Whole frames only on a stream: what the socket does not take now waits in a bounded
        buffer (a stalled client loses whole frames, never half of one)."""
        c = self.conn
        if c.port is None:
            return
        if len(self._tx) + len(buf) > TCP_TX_LIMIT_BYTES:
            self.write_errors += 1  # drop this frame: the client is not reading
        else:
            self._tx += buf
        try:
            while self._tx:
                n = c.port.send(self._tx)
                if n <= 0:
                    break
                self.bytes_out += n
                del self._tx[:n]
        except (BlockingIOError, InterruptedError):
            self.tx_backlog_max = max(self.tx_backlog_max, len(self._tx))
        except OSError:
            self.write_errors += 1
            self._drop_tcp_client()

    def close(self) -> None:
        try:
            self.conn.close()
        except (OSError, AttributeError):  # closing must never fail a shutdown
            self.write_errors += 0
