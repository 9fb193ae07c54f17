"""One MAVLink link of the companion: open from a URL, non-blocking receive, send, .tlog, counters.

URL forms are pymavlink's: ``udpin:HOST:PORT``, ``udpout:HOST:PORT``, ``tcp:HOST:PORT``,
``tcpin:HOST:PORT``, or a serial device, with its baud either as ``DEVICE,BAUD`` or ``--baud``.

Hostile input never crashes or stalls the receive loop: malformed, truncated or badly signed
frames come out of pymavlink's robust parser as ``BAD_DATA`` and are counted here; an exception
inside the parser is counted and its buffer dropped; every receive call is bounded.
"""

from __future__ import annotations

import contextlib
import re
import struct
import time
from dataclasses import dataclass, field

from companion.core.errors import UserError
from companion.framing import reset_parser, split_frames
from companion.mavlink import mavlink, mavutil
from companion.signing import enable_signing, signing_counts

NET_PREFIXES = ("udpin:", "udpout:", "udp:", "tcp:", "tcpin:", "udpbcast:")
DEFAULT_BAUD = 57600
_SERIAL = re.compile(r"^(/|COM\d+)")  # a device path (/dev/ttyUSB0, a pty) or a Windows COM port
_EXAMPLES = "udpin:127.0.0.1:14540, udpout:127.0.0.1:14550, tcp:127.0.0.1:5760 or /dev/ttyUSB0,57600"


def split_device(url: str, baud: int | None, where: str | None = None) -> tuple[str, int]:
    """``/dev/ttyACM0,57600`` -> (device, 57600); network URLs pass through (baud unused)."""
    if url.startswith(NET_PREFIXES):
        return url, baud or DEFAULT_BAUD
    if "," in url:
        dev, _, b = url.rpartition(",")
        try:
            return dev, int(b)
        except ValueError:
            raise UserError(f"{where or f'link {url!r}'}: baud after ',' must be an integer, got {b!r}") from None
    return url, baud or DEFAULT_BAUD


def check_url(url: str, where: str | None = None) -> None:
    """Refuse a link URL pymavlink cannot open as meant (``where`` names it in the message, e.g.
    ``--link 'x'``): a network URL with a malformed HOST:PORT, or neither a network URL nor a
    serial device."""
    where = where or f"link {url!r}"
    if not url:
        raise UserError(f"{where}: empty link URL (expected e.g. {_EXAMPLES})")
    for p in NET_PREFIXES:
        if url.startswith(p):
            host, sep, port = url[len(p):].rpartition(":")
            if not sep or not host or not port.isdigit() or not (0 < int(port) < 65536):
                raise UserError(f"{where}: expected {p}HOST:PORT with a port in 1..65535")
            return
    if not _SERIAL.match(url):
        raise UserError(f"{where}: unknown link URL (expected udpin:/udpout:/udp:/tcpin:/tcp:HOST:PORT or a serial "
                        f"device such as /dev/ttyUSB0,57600)")


class TlogWriter:
    """A MAVLink telemetry log: each frame preceded by its 8-byte big-endian Unix time in usec.

    This is the format MAVExplorer, mavlogdump and QGroundControl read; both directions go in.
    """

    def __init__(self, path):
        self._f = open(path, "xb")  # noqa: SIM115 - never overwrite; lives as long as the flight

    def write(self, frame: bytes) -> None:
        if self._f is not None:
            usec = int(time.time() * 1e6)
            self._f.write(struct.pack(">Q", usec) + bytes(frame))

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None


@dataclass
class LinkCounters:
    received: int = 0
    sent: int = 0
    bad_frames: int = 0  # BAD_DATA from the parser: malformed, truncated, bad CRC, bad signature
    parser_errors: int = 0  # exceptions inside the parser (buffer dropped)
    send_errors: int = 0
    unknown_frames: int = 0  # frames of message ids we do not know (random junk often parses as these)
    skipped: int = 0  # frames of ids the companion never reads, not decoded (still in the .tlog)
    bad_bytes: int = 0
    bad_reasons: dict = field(default_factory=dict)


class Link:
    def __init__(self, conn, name: str, url: str, tlog: TlogWriter | None = None,
                 skip_ids: frozenset[int] = frozenset()):
        self.conn = conn
        self.name = name
        self.url = url
        self.tlog = tlog
        self.counters = LinkCounters()
        self.skip_ids = skip_ids
        # read raw and parse ourselves when it is a real pymavlink connection
        self._raw = isinstance(conn, mavutil.mavfile) and hasattr(conn, "recv")
        self._batch: bytearray | None = None  # corked (cork()): frames sent, not yet written
        self._udp = isinstance(conn, mavutil.mavudp)

    def fileno(self) -> int | None:
        for obj in (getattr(self.conn, "port", None), self.conn):
            try:
                fd = obj.fileno()
                if isinstance(fd, int) and fd >= 0:
                    return fd
            except Exception:  # noqa: BLE001, S112 - some connection kinds have no fd
                continue
        fd = getattr(self.conn, "fd", None)
        return fd if isinstance(fd, int) and fd >= 0 else None

    def _next_messages(self) -> list | None:
        """The messages of the next read (None: nothing waiting). Bypasses pymavlink's per-message
        bookkeeping, and frames of message ids in ``skip_ids`` arriving alone in a read are not
        decoded at all (logged to the .tlog raw, counted): most of a vehicle's telemetry is
        attitude/GPS the companion never reads, and at a high speed-up decoding it costs the CPU
        the setpoint stream needs."""
        if not self._raw:
            m = self.conn.recv_msg()
            return None if m is None else [m]
        mav = self.conn.mav
        data = self.conn.recv(4096)
        if not data:
            msgs = mav.parse_buffer(b"") if mav.buf_len() else None
            return msgs or None
        if self.skip_ids and mav.buf_len() == 0 and data[:1] == b"\xfd":
            data = self._drop_skipped(data)
            if not data:
                return []
        msgs = mav.parse_buffer(data) or []
        if self._udp and mav.buf_len():
            # A datagram carries whole frames: what is left is a truncated frame (junk). Kept, it
            # would swallow the next datagram, a lockstep vehicle's whole tick (as the mock does).
            self.counters.bad_frames += 1
            self.counters.bad_reasons["truncated datagram"] = self.counters.bad_reasons.get("truncated datagram", 0) + 1
            reset_parser(mav)
        return msgs

    def _drop_skipped(self, data: bytes) -> bytes:
        """The datagram without its whole frames of ids in ``skip_ids`` (logged raw, counted); junk
        and the frames we read stay, in order, for the parser (a lockstep vehicle sends a tick's
        frames in one datagram)."""
        keep = []
        for msgid, frame in split_frames(data):
            if msgid is not None and msgid in self.skip_ids:
                self.counters.skipped += 1
                if self.tlog is not None:
                    self.tlog.write(frame)
            else:
                keep.append(frame)
        return keep[0] if len(keep) == 1 else b"".join(keep)

    def poll(self, max_messages: int = 200) -> list:
        """Every message waiting now (at most ``max_messages`` reads); never blocks; BAD_DATA not returned."""
        out = []
        c = self.counters
        for _ in range(max_messages):
            try:
                msgs = self._next_messages()
            except (OSError, EOFError) as e:
                c.parser_errors += 1
                c.bad_reasons[type(e).__name__] = c.bad_reasons.get(type(e).__name__, 0) + 1
                break
            except Exception as e:  # noqa: BLE001 - a parser bug on hostile bytes must not kill the loop
                c.parser_errors += 1
                c.bad_reasons[type(e).__name__] = c.bad_reasons.get(type(e).__name__, 0) + 1
                reset_parser(self.conn.mav)
                continue
            if msgs is None:
                break
            for msg in msgs:
                mtype = msg.get_type()
                if mtype == "BAD_DATA":
                    c.bad_frames += 1
                    c.bad_bytes += len(getattr(msg, "data", b"") or b"")
                    key = " ".join(str(getattr(msg, "reason", "?")).split(" ")[0:3])
                    if len(c.bad_reasons) < 50 or key in c.bad_reasons:
                        c.bad_reasons[key] = c.bad_reasons.get(key, 0) + 1
                    continue
                if mtype.startswith("UNKNOWN"):
                    c.unknown_frames += 1  # pymavlink does not CRC-check unknown ids: junk, not data
                    continue
                c.received += 1
                if self.tlog is not None:
                    with contextlib.suppress(Exception):  # an unpackable oddity is not worth a crash
                        self.tlog.write(msg.get_msgbuf())
                out.append(msg)
        return out

    def send(self, msg) -> bool:
        mav = self.conn.mav
        try:
            if self._batch is None:
                mav.send(msg)
            else:
                out, mav.file = mav.file, self
                try:
                    mav.send(msg)  # packed (sequence, signature) as ever, into self.write
                finally:
                    mav.file = out
        except OSError:
            self.counters.send_errors += 1
            return False
        self.counters.sent += 1
        if self.tlog is not None:
            self.tlog.write(msg.get_msgbuf())
        return True

    def cork(self) -> None:
        """From now on, sent frames wait for ``flush()`` and go out in one write (one datagram on
        UDP: a lockstep tick's setpoints and its answer wake the vehicle once, not three times)."""
        if self._raw and isinstance(self.conn, mavutil.mavudp):
            self._batch = bytearray()

    def write(self, buf: bytes) -> None:
        """pymavlink's ``file.write`` while corked."""
        self._batch += buf

    def flush(self, uncork: bool = False) -> None:
        """Write what the cork held (and with ``uncork`` stop holding)."""
        batch = self._batch
        if uncork:
            self._batch = None
        if batch:
            data = bytes(batch)
            if not uncork:
                self._batch = bytearray()
            try:
                self.conn.write(data)
            except OSError:
                self.counters.send_errors += 1

    def signing(self) -> dict[str, int]:
        return signing_counts(self.conn)

    def close(self) -> None:
        with contextlib.suppress(Exception):  # closing at exit, nothing to do about it
            self.conn.close()


# High-rate telemetry the companion never reads (it keeps LOCAL_POSITION_NED, SYSTEM_TIME, HEARTBEAT,
# SYS_STATUS for the readiness to arm ...).
UNUSED_TELEMETRY_IDS = frozenset({
    mavlink.MAVLINK_MSG_ID_ATTITUDE, mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, mavlink.MAVLINK_MSG_ID_GPS_RAW_INT,
    mavlink.MAVLINK_MSG_ID_VFR_HUD, mavlink.MAVLINK_MSG_ID_HOME_POSITION,
    mavlink.MAVLINK_MSG_ID_RAW_IMU, mavlink.MAVLINK_MSG_ID_SCALED_IMU, mavlink.MAVLINK_MSG_ID_SCALED_IMU2,
    mavlink.MAVLINK_MSG_ID_SCALED_PRESSURE, mavlink.MAVLINK_MSG_ID_HIGHRES_IMU, mavlink.MAVLINK_MSG_ID_ALTITUDE,
    mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW, mavlink.MAVLINK_MSG_ID_RC_CHANNELS, mavlink.MAVLINK_MSG_ID_VIBRATION,
    mavlink.MAVLINK_MSG_ID_ESTIMATOR_STATUS, mavlink.MAVLINK_MSG_ID_ODOMETRY,
    mavlink.MAVLINK_MSG_ID_NAV_CONTROLLER_OUTPUT,
})


def open_link(url: str, name: str, sysid: int, compid: int, baud: int | None = None,
              secret: bytes | None = None, tlog: TlogWriter | None = None,
              skip_ids: frozenset[int] = UNUSED_TELEMETRY_IDS) -> Link:
    """Open a pymavlink connection as system ``sysid``; errors become UserError naming the URL."""
    check_url(url)
    device, baud_rate = split_device(url, baud)
    try:
        conn = mavutil.mavlink_connection(device, baud=baud_rate, source_system=sysid,
                                          source_component=compid, autoreconnect=True)
    except (OSError, ValueError) as e:
        raise UserError(f"{name} link {url!r}: cannot open: {e}") from None
    except ImportError as e:
        raise UserError(f"{name} link {url!r}: a serial link needs pyserial "
                        f"(pip install 'tuav[serial]'): {e}") from None
    except Exception as e:  # noqa: BLE001 - pymavlink raises assorted types for a bad device
        raise UserError(f"{name} link {url!r}: cannot open: {type(e).__name__}: {e}") from None
    conn.mav.robust_parsing = True
    if secret is not None:
        enable_signing(conn, secret)
    return Link(conn, name, url, tlog, skip_ids)
