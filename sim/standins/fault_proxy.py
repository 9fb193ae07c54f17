"""A MAVLink fault proxy between a companion and an autopilot (``tuav fault-proxy``).

The mock vehicle injects link faults itself (``tuav mock-vehicle --faults``); a real autopilot
does not, so this proxy sits on the companion's link and applies the same spec (sim/standins/faults.py)
with the same code (sim/standins/mock_vehicle/link_faults.LinkFaults): loss, latency, duplication,
reordering, garbage bytes and blackouts, on whole MAVLink frames (split by companion/framing.py),
in both directions, timed in the **autopilot's** vehicle seconds. The faults that act inside the
vehicle (``override``, ``nak``, ``refuse_mode``) need the mock and are refused here.

::

    companion --autopilot udpin:127.0.0.1:C  <--udp-->  proxy  <--udp/tcp-->  autopilot

    tuav fault-proxy --companion udpout:127.0.0.1:C --faults SPEC --speedup X \
                     --autopilot udpin:127.0.0.1:14540 (PX4) | tcp:127.0.0.1:5760 (ArduPilot)

Directions keep the mock's names: ``out`` is autopilot -> companion (what the vehicle sends;
``garbage`` applies there, as on the mock), ``in`` is companion -> autopilot.

Vehicle time is the autopilot's ``time_boot_ms`` read from the header and first payload bytes of
its ATTITUDE / LOCAL_POSITION_NED / GLOBAL_POSITION_INT frames (no decoding), run on between two
stamps by the wall clock times ``speedup``: a 50 ms latency at 10x is 5 ms of wall time, and a
blackout starts when the autopilot's own clock says so. Every socket is bound to 127.0.0.1 (a
SITL in its own namespace: run the proxy there with ``nsenter``, as the companion is).
"""

from __future__ import annotations

import contextlib
import select
import socket
import struct
import time
from dataclasses import dataclass, field

import numpy as np

from companion.core.errors import UserError
from companion.framing import STX_V1, STX_V2, split_frames
from companion.jsonlog import JsonLinesLog
from companion.mavlink import mavlink
from sim.standins.faults import FaultSpec
from sim.standins.mock_vehicle.link_faults import LinkFaults

LOOPBACK_HOSTS = ("127.0.0.1", "localhost")
URL_KINDS = ("udpin", "udpout", "tcp")
READ_BYTES = 65536
MAX_READS_PER_POLL = 256
POLL_S = 0.05  # longest select wait (wall), so a stop request and blackout edges are seen promptly
TCP_CONNECT_RETRY_S = 0.2
# Messages whose payload starts with uint32 time_boot_ms (MAVLink orders fields by size, and these
# have no 8-byte field); enough of them flow on every autopilot link to keep the clock fresh.
TIME_BOOT_FIRST = frozenset((mavlink.MAVLINK_MSG_ID_ATTITUDE, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                             mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT))
_V2_HEADER = 10
MAX_FRAME_BYTES = 280  # MAVLink 2: 10 header + 255 payload + 2 CRC + 13 signature
TCP_TX_LIMIT_BYTES = 1 << 20  # an autopilot that reads nothing for ~1 MB loses whole frames
_V1_HEADER = 6


def time_boot_ms(msgid: int | None, frame: bytes) -> int | None:
    """time_boot_ms of a whole frame of one of TIME_BOOT_FIRST, read without decoding; else None.
    (MAVLink 2 drops trailing zero bytes of a payload: what is missing reads as zero.)"""
    if msgid not in TIME_BOOT_FIRST or len(frame) < 2:
        return None
    header = _V2_HEADER if frame[0] == STX_V2 else _V1_HEADER
    payload = frame[header:header + min(frame[1], 4)]
    return struct.unpack("<I", payload.ljust(4, b"\0"))[0]


class FrameStream:
    """Whole frames out of received chunks. A datagram is split as it is (a truncated frame in it
    goes on as junk); a TCP stream keeps a frame cut between two reads until the rest arrives."""

    def __init__(self, stream: bool):
        self.stream = stream
        self._tail = b""

    def feed(self, chunk: bytes) -> list[tuple[int | None, bytes]]:
        data = self._tail + chunk if self.stream else chunk
        self._tail = b""
        items = list(split_frames(data))
        if self.stream:
            # Trailing junk that begins with a frame start may be a frame cut by the read: keep it
            # (at most one frame's length) and split it again with what comes next.
            k = len(items)
            while k > 0 and items[k - 1][0] is None:
                k -= 1
            for j in range(k, len(items)):
                if items[j][1][0] in (STX_V2, STX_V1):
                    tail = b"".join(chunk for _, chunk in items[j:])
                    if len(tail) < MAX_FRAME_BYTES:
                        self._tail, items = tail, items[:j]
                    break
        return items


class ClockFromStamps:
    """The autopilot's vehicle time: its last time_boot_ms, run on by wall time x speed-up, never
    backwards. Before the first stamp (ArduPilot streams nothing timed until a client asks) it runs
    from 0 at the proxy's start: an underestimate, which the first stamp corrects forwards."""

    def __init__(self, speedup: float, wall=time.monotonic):
        self.speedup = speedup
        self.wall = wall
        self._stamp_s: float | None = None
        self._stamp_wall = wall()
        self._last = 0.0

    def stamp(self, t_boot_ms: int) -> None:
        self._stamp_s, self._stamp_wall = t_boot_ms / 1000.0, self.wall()

    @property
    def started(self) -> bool:
        return self._stamp_s is not None

    def now(self) -> float:
        base = 0.0 if self._stamp_s is None else self._stamp_s
        self._last = max(self._last, base + (self.wall() - self._stamp_wall) * self.speedup)
        return self._last

    def wall_until(self, t_s: float) -> float:
        return max(0.0, (t_s - self.now()) / self.speedup)


def parse_url(url: str, where: str) -> tuple[str, int]:
    """(kind, port) of udpin:/udpout:/tcp:127.0.0.1:PORT; anything else, or another host, a UserError."""
    kind, sep, rest = url.partition(":")
    host, sep2, port = rest.rpartition(":")
    if not sep or not sep2 or kind not in URL_KINDS or not port.isdigit() or not 0 < int(port) < 65536:
        raise UserError(f"{where} {url!r}: expected udpin:, udpout: or tcp:127.0.0.1:PORT (port 1..65535)")
    if host not in LOOPBACK_HOSTS:
        raise UserError(f"{where} {url!r}: the fault proxy talks to 127.0.0.1 only, got host {host!r}")
    return kind, int(port)


class Endpoint:
    """One side of the proxy: a UDP socket (udpin: bound to the port, replies to the last sender;
    udpout: bound to an ephemeral loopback port, sends to the port) or a TCP client (reconnects)."""

    def __init__(self, url: str, where: str):
        self.url = url
        self.kind, self.port = parse_url(url, where)
        self.frames = FrameStream(stream=self.kind == "tcp")
        self.peer: tuple[str, int] | None = None
        self.sock: socket.socket | None = None
        self.connected = False
        self._next_connect = 0.0
        self.sent_frames = 0
        self.received_frames = 0
        self.write_errors = 0
        self._tx = bytearray()  # tcp: bytes the socket has not taken yet (whole frames only)
        if self.kind == "tcp":
            self._connect()
            return
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind(("127.0.0.1", self.port if self.kind == "udpin" else 0))
        except OSError as e:
            self.sock.close()
            raise UserError(f"{where} {url!r}: cannot bind 127.0.0.1:{self.port}: {e.strerror}") from None
        self.sock.setblocking(False)
        if self.kind == "udpout":
            self.peer = ("127.0.0.1", self.port)
        self.connected = True

    def _connect(self) -> None:
        """A TCP client, tried again every TCP_CONNECT_RETRY_S until the autopilot's port listens."""
        if time.monotonic() < self._next_connect:
            return
        self._next_connect = time.monotonic() + TCP_CONNECT_RETRY_S
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        try:
            s.bind(("127.0.0.1", 0))
            s.connect(("127.0.0.1", self.port))
        except OSError:
            s.close()
            return
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        s.setblocking(False)
        self.sock, self.connected, self.frames, self._tx = s, True, FrameStream(stream=True), bytearray()

    def _lost(self) -> None:
        with contextlib.suppress(OSError):
            self.sock.close()
        self.sock, self.connected = None, False

    def fileno(self) -> int | None:
        if self.kind == "tcp" and not self.connected:
            self._connect()
        return self.sock.fileno() if self.sock is not None else None

    def read(self) -> list[tuple[int | None, bytes]]:
        """Every whole frame (and junk run) available now; never blocks."""
        out: list[tuple[int | None, bytes]] = []
        for _ in range(MAX_READS_PER_POLL):
            if self.sock is None:
                break
            try:
                data, addr = self.sock.recvfrom(READ_BYTES)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                if self.kind == "tcp":
                    self._lost()
                break
            if not data:
                if self.kind == "tcp":
                    self._lost()  # the autopilot closed: connect again
                break
            if self.kind == "udpin":
                self.peer = addr
            items = self.frames.feed(data)
            self.received_frames += sum(1 for m, _ in items if m is not None)
            out += items
        return out

    def write(self, frame: bytes) -> None:
        if self.sock is None or (self.kind != "tcp" and self.peer is None):
            self.write_errors += 1  # nobody to send to yet (a udpin side before its peer spoke)
            return
        if self.kind == "tcp":
            self._write_stream(frame)
            return
        try:
            self.sock.sendto(frame, self.peer)
            self.sent_frames += 1
        except OSError:  # a full socket buffer (or no listener yet) drops the frame, as a radio would
            self.write_errors += 1

    def _write_stream(self, frame: bytes) -> None:
        if len(self._tx) + len(frame) > TCP_TX_LIMIT_BYTES:
            self.write_errors += 1
            return
        self._tx += frame
        self.sent_frames += 1
        try:
            while self._tx:
                n = self.sock.send(self._tx)
                if n <= 0:
                    break
                del self._tx[:n]
        except (BlockingIOError, InterruptedError):
            return  # the rest goes with the next write
        except OSError:
            self.write_errors += 1
            self._lost()

    def close(self) -> None:
        if self.sock is not None:
            with contextlib.suppress(OSError):
                self.sock.close()
            self.sock = None

    def stats(self) -> dict:
        return {"url": self.url, "received_frames": self.received_frames, "sent_frames": self.sent_frames,
                "write_errors": self.write_errors}


def check_link_faults_only(spec: FaultSpec, where: str = "--faults") -> None:
    """The proxy acts on the link; a fault inside the vehicle (override, nak, refuse_mode) needs the mock."""
    inside = [k for k, v in (("override", spec.overrides), ("nak", spec.nak_commands),
                             ("refuse_mode", spec.refuse_modes)) if v]
    if inside:
        raise UserError(f"{where}: {', '.join(inside)} act inside the vehicle (tuav mock-vehicle --faults); the fault "
                        "proxy applies link faults only: loss, latency_ms, dup, reorder, garbage, blackout")


@dataclass
class FaultProxy:
    """The proxy's state; ``poll`` moves what is there, ``run`` polls until told to stop."""

    autopilot: Endpoint
    companion: Endpoint
    spec: FaultSpec
    speedup: float = 1.0
    seed: int = 0
    events_path: str | None = None
    clock: ClockFromStamps = field(init=False)
    faults: LinkFaults = field(init=False)

    def __post_init__(self):
        check_link_faults_only(self.spec)
        self.clock = ClockFromStamps(self.speedup)
        self._log = JsonLinesLog(path=self.events_path, mode="a", name="tuav.fault_proxy") if self.events_path else None
        self.faults = LinkFaults(self.spec, np.random.default_rng(np.random.SeedSequence(self.seed)), self.event)
        self.junk_runs = 0
        self.event("start", faults=self.spec.to_dict(), seed=self.seed, speedup=self.speedup,
                   autopilot=self.autopilot.url, companion=self.companion.url)

    def event(self, kind: str, t_s: float | None = None, /, **fields) -> None:
        if self._log is not None:
            t = self.clock.now() if t_s is None else t_s
            self._log.write({"t_vehicle_s": round(float(t), 4), "src": "fault_proxy", "event": kind, **fields})

    def poll(self, wait_s: float = POLL_S) -> None:
        """Wait for traffic (at most wait_s, less when a held frame falls due), pass it on through the faults."""
        due = self.faults.next_due_s()
        if due is not None:
            wait_s = min(wait_s, self.clock.wall_until(due))
        fds = [fd for fd in (self.autopilot.fileno(), self.companion.fileno()) if fd is not None]
        if fds:
            select.select(fds, [], [], wait_s)
        else:
            time.sleep(wait_s)
        for msgid, frame in self.autopilot.read():
            t = time_boot_ms(msgid, frame)
            if t is not None:
                self.clock.stamp(t)
            now = self.clock.now()
            self.faults.update(now)
            self.junk_runs += msgid is None
            for f in self.faults.outgoing(0, frame, now):
                self.companion.write(f)
        now = self.clock.now()
        self.faults.update(now)
        for msgid, frame in self.companion.read():
            self.junk_runs += msgid is None
            for f in self.faults.incoming(0, frame, now):
                self.autopilot.write(f)
        for h in self.faults.due(self.clock.now()):
            (self.companion if h.direction == "out" else self.autopilot).write(h.item)

    def run(self, should_stop, max_wall_s: float | None = None) -> None:
        t0 = time.monotonic()
        while not should_stop() and (max_wall_s is None or time.monotonic() - t0 < max_wall_s):
            self.poll()

    def stats(self) -> dict:
        return {"faults": self.faults.counters.as_dict(), "autopilot": self.autopilot.stats(),
                "companion": self.companion.stats(), "junk_runs": self.junk_runs,
                "vehicle_s": round(self.clock.now(), 3)}

    def close(self) -> None:
        self.event("stop", **self.stats())
        self.autopilot.close()
        self.companion.close()
        if self._log is not None:
            self._log.close()
