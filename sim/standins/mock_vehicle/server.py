"""The mock vehicle's loop: links in, vehicle logic, physics and telemetry out, on a vehicle
clock that runs ``speedup`` times faster than the wall clock.

The loop runs in wall time and sleeps in ``select`` on the links' sockets until the next thing
is due (a telemetry message, a held frame, a fault event), so it does not spin a core. Physics
and telemetry advance in vehicle time in steps of at most ``physics_step_s``: every message is
stamped with the vehicle time of the step it belongs to, whatever the wall-clock jitter.
"""

from __future__ import annotations

import struct
import threading
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from companion import lockstep
from companion.framing import reset_parser
from companion.mavlink import command_name, mavlink
from companion.signing import enable_signing, keep_signing_clock, sign_encoder, signing_counts
from companion.waiting import wait_readable
from sim.standins.faults import FaultSpec
from sim.standins.mock_vehicle.events import EventLog
from sim.standins.mock_vehicle.link_faults import LinkFaults
from sim.standins.mock_vehicle.links import Link
from sim.standins.mock_vehicle.vehicle import Faults, MockVehicle, VehicleConfig

MIN_SLEEP_WALL_S = 0.001   # batch work below this: no busy spinning at high speedups
MAX_SLEEP_WALL_S = 0.02
ASK_AGAIN_WALL_S = 0.05  # lockstep: repeat an unanswered tick request this often (wall)
PEER_SILENT_WALL_S = 30.0  # lockstep: a peer that answers nothing this long has crashed; go on without it
CATCH_UP_MAX_STEPS = 200   # physics steps per loop iteration when far behind (e.g. after a pause)
SUMMARY_EVERY_S = 10.0     # vehicle seconds between bad-input summaries
LATE_LOOP_MS = 50.0        # a loop iteration this late (wall) is counted: the machine is overloaded


@dataclass
class ServerConfig:
    links: list[str]
    vehicle: VehicleConfig
    speedup: float = 1.0
    faults: FaultSpec = field(default_factory=FaultSpec)
    seed: int = 0
    signing_key: bytes | None = None
    physics_step_s: float = 0.02
    # Lockstep (companion.lockstep): the links whose peers must answer each tick, in asking order;
    # None: free-running at ``speedup``.
    lockstep: tuple[int, ...] | None = None
    lockstep_step_s: float = 0.05


class _Capture:
    """The encoder's 'file': keeps the last packed frame so it can go to every link."""

    def __init__(self):
        self.buf = b""

    def write(self, buf) -> None:
        self.buf = bytes(buf)


class MockVehicleServer:
    def __init__(self, cfg: ServerConfig, events: EventLog | None = None):
        if not cfg.links:
            raise ValueError("at least one link")
        if not cfg.speedup > 0:
            raise ValueError("speedup must be > 0")
        self.cfg = cfg
        self.events = events if events is not None else EventLog()
        spec = cfg.faults
        vcfg = cfg.vehicle
        vcfg.faults = Faults(nak_commands=frozenset(spec.nak_commands), refuse_modes=frozenset(spec.refuse_modes),
                             refuse_fence=spec.refuse_fence)
        self.vehicle = MockVehicle(vcfg, self.events)
        self.vehicle.boot_unix_s = time.time()
        self.vehicle.wall_clock = None if cfg.lockstep is not None else time.monotonic  # lockstep: vehicle time only
        self.links: list[Link] = []
        self._capture = _Capture()
        self.encoder = mavlink.MAVLink(self._capture, vcfg.sysid, vcfg.compid)
        self.faults = (LinkFaults(spec, np.random.default_rng(np.random.SeedSequence(cfg.seed)), self.events)
                       if spec.link_faults else None)
        self._overrides = list(spec.overrides)
        self._stop = threading.Event()
        self.sim_t = 0.0
        self._wall0: float | None = None
        # per (link index, message id): message rates are per link, as on PX4 and ArduPilot
        self._next_due: dict[tuple[int, int], float] = {}
        self._sched_rate: dict[tuple[int, int], float] = {}
        self._next_summary_s = SUMMARY_EVERY_S
        self._bad_reported = 0
        self.counters: dict[str, int] = {"messages_in": 0, "messages_out": 0, "own_echo": 0, "unknown_msgid": 0,
                                         "parser_errors": 0, "late_loops": 0}
        self.max_loop_gap_ms = 0.0
        self.bad_frames: dict[str, int] = {}
        self.peers: set[tuple[int, int]] = set()
        self.ready = threading.Event()  # set once every link is open
        self._tick_replies: set[tuple[int, int]] = set()  # lockstep: (link index, ts1) answered
        self._peer_due_ns: dict[int, int] = {}  # lockstep: the tick (ns) from which a peer is waited for again
        self._hold: int | None = None  # lockstep: the link of the peer one tick behind (the last asked)
        self._held_chunks: deque[bytes] = deque()  # ... its datagrams, not handled yet
        self._held_answered_ns = -1  # ... the latest tick it has answered, taken

    # ------------------------------------------------------------------ lifecycle
    def open(self) -> None:
        try:
            for url in self.cfg.links:
                link = Link(url, self.cfg.vehicle.sysid, self.cfg.vehicle.compid)
                self.links.append(link)
                if self.cfg.signing_key is not None:
                    enable_signing(link.conn, self.cfg.signing_key)
        except Exception:
            self.close()
            raise
        if self.cfg.signing_key is not None:
            sign_encoder(self.encoder, self.cfg.signing_key, link_id=0)
        v = self.vehicle
        self.events("start", 0.0, flavour=v.fl.name, sysid=v.cfg.sysid, links=list(self.cfg.links),
                    speedup=self.cfg.speedup, home_ned_m=list(v.home[:2]), signing=self.cfg.signing_key is not None,
                    faults=self.cfg.faults.to_dict() if self.cfg.faults.any else None, seed=self.cfg.seed)
        self.ready.set()

    def request_stop(self) -> None:
        self._stop.set()

    def close(self) -> None:
        for link in self.links:
            link.flush()
            link.close()

    def vehicle_time_s(self) -> float:
        if self.cfg.lockstep is not None:
            return self.sim_t
        if self._wall0 is None:
            return 0.0
        return (time.monotonic() - self._wall0) * self.cfg.speedup

    def serve(self, max_vehicle_s: float | None = None) -> None:
        """Run until request_stop() (or a signal handler calls it), or ``max_vehicle_s``."""
        if not self.links:
            self.open()
        if self.cfg.lockstep is not None:
            try:
                self._serve_lockstep(max_vehicle_s)
            finally:
                self.events("stop", self.sim_t, **self.stats())
                self.close()
            return
        self._wall0 = time.monotonic()
        self._emit_due(0.0)
        last_wall = time.monotonic()
        try:
            while not self._stop.is_set():
                wall = time.monotonic()
                gap_ms = (wall - last_wall) * 1000.0
                last_wall = wall
                self.max_loop_gap_ms = max(self.max_loop_gap_ms, gap_ms)
                if gap_ms > LATE_LOOP_MS:
                    self.counters["late_loops"] += 1  # this process was not scheduled for a while
                now_v = self.vehicle_time_s()
                if max_vehicle_s is not None and now_v >= max_vehicle_s:
                    break
                self._receive(now_v)
                self._advance(now_v)
                self._release_held(now_v)
                self._wait(now_v)
        finally:
            self.events("stop", self.sim_t, **self.stats())
            self.close()

    # ------------------------------------------------------------------ lockstep
    def _serve_lockstep(self, max_vehicle_s: float | None) -> None:
        """Each tick: ask the peers on the lockstep links, one after the other, to answer its
        TIMESYNC; once the last has, advance by one tick (physics, telemetry, faults) and ask again.
        A peer whose last answer named a later tick (``tc1``, companion.lockstep) is not asked
        before it; its telemetry waits in its link's cork meanwhile and goes with that request.

        The last peer in the order (the companion) runs one tick behind: it is asked for tick k and
        the vehicle goes on to tick k+1 once it has answered tick k-1, so the two processes work at
        the same time instead of waiting for each other. Its messages are read as they come but
        handled only when that answer is taken (``_take_held``), at a fixed point of vehicle time:
        what it sent about tick k acts from tick k+2 (a control latency of one tick), whatever the
        scheduling. Before the first tick a HELLO is asked, so nothing is sent before every peer
        listens. A request not answered is repeated every ASK_AGAIN_WALL_S (a peer still starting,
        a lost datagram); the barrier's own messages bypass the fault layer (a blackout must not
        stop vehicle time)."""
        order, step = list(self.cfg.lockstep), self.cfg.lockstep_step_s
        if not self.cfg.faults.garbage:  # (garbage bytes in a datagram of many frames would eat the rest)
            for link in self.links:
                link.cork()  # each peer gets its tick in one datagram, with the request (_send_to)
        k, asking, want, started = 0, 0, lockstep.HELLO_NS, False
        outstanding: list[int] = []  # ticks (ns) asked of the held peer, not taken yet
        asking_held_up = False  # waiting for the held peer to catch up before asking another
        next_ask_wall = next_ask_held_wall = 0.0  # when to repeat the request to the peer asked / the held one
        asked_since = time.monotonic()
        while not self._stop.is_set():
            self._receive(self.sim_t)
            waiting_for = order[asking] if asking < len(order) else self._hold
            for i in [i for i in order if (i, lockstep.BYE_NS) in self._tick_replies
                      or (time.monotonic() - asked_since > PEER_SILENT_WALL_S and i == waiting_for)]:
                why = "said goodbye" if (i, lockstep.BYE_NS) in self._tick_replies else "silent (crashed?)"
                self.events("lockstep_peer_left", self.sim_t, link=self.links[i].url, reason=why)
                pos = order.index(i)
                order.remove(i)
                if pos < asking:
                    asking -= 1
                self._tick_replies.discard((i, lockstep.BYE_NS))
                if i == self._hold:
                    self._drop_hold()
                    outstanding = []
                asked_since = time.monotonic()
            if not order:  # every peer left: free-run no further, stop
                break
            asking = min(asking, len(order))
            # a peer with nothing to do before a later tick said so (its answer's tc1): not waited for
            while asking < len(order) and want >= 0 and self._peer_due_ns.get(order[asking], 0) > want:
                asking += 1
            if asking < len(order):
                i = order[asking]
                held = i == self._hold
                # another peer (the emulator) is asked only once the held one has caught up: what it
                # sends (rUAV reports) must not reach the held peer before the tick it is working on
                asking_held_up = not held and bool(outstanding) and not self._take_held(outstanding[-1])
                if not held and not asking_held_up:
                    outstanding = []
                if held and want not in outstanding:
                    self._send_to(i, lockstep.request(want))  # answered later, taken before the tick after next
                    outstanding.append(want)
                    next_ask_held_wall = time.monotonic() + ASK_AGAIN_WALL_S
                if not asking_held_up and (held or (i, want) in self._tick_replies):
                    self._tick_replies.clear()
                    asking += 1
                    next_ask_wall = 0.0
                    asked_since = time.monotonic()
                    continue
            elif self._hold is None or len(outstanding) < 2 or self._take_held(outstanding[-2]):
                outstanding = outstanding[-1:]
                asking, next_ask_wall, asked_since = 0, 0.0, time.monotonic()
                if started:
                    k += 1
                    t = k * step
                    if max_vehicle_s is not None and t > max_vehicle_s:
                        break
                    self._advance(t)
                    self._release_held(t)
                    for i, link in enumerate(self.links):
                        if i not in order:
                            link.flush()  # nobody is asked on it (or no more)
                else:
                    started = True
                    self._hold = order[-1]
                    self._emit_due(0.0)
                want = lockstep.tick_ns(self.sim_t)
                continue
            # waiting: for the peer asked, or for the held peer's answer to the tick before
            wall = time.monotonic()
            if asking < len(order) and not asking_held_up:
                if wall >= next_ask_wall:
                    self._send_to(order[asking], lockstep.request(want))
                    next_ask_wall = wall + ASK_AGAIN_WALL_S
                again = next_ask_wall
            else:
                if wall >= next_ask_held_wall:
                    self._send_to(self._hold, lockstep.request(outstanding[-1]))
                    next_ask_held_wall = wall + ASK_AGAIN_WALL_S
                again = next_ask_held_wall
            wait_readable([link.fileno() for link in self.links], max(0.0, min(again - wall, MAX_SLEEP_WALL_S)),
                          idle_s=MIN_SLEEP_WALL_S)

    def _take_held(self, upto_ns: int) -> bool:
        """Handle the held peer's messages, in the order sent, up to its answer to tick ``upto_ns``
        (or a later one); whether that answer has come. Its datagrams end with its answers (its
        link is corked), so they are taken whole."""
        i = self._hold
        while self._held_answered_ns < upto_ns and self._held_chunks and (i, lockstep.BYE_NS) not in self._tick_replies:
            chunk = self._held_chunks.popleft()
            for msg in self._parse(self.links[i], chunk, self.sim_t):
                if lockstep.is_reply(msg):
                    if msg.ts1 == lockstep.BYE_NS:
                        self._tick_replies.add((i, msg.ts1))
                    else:
                        self._held_answered_ns = max(self._held_answered_ns, msg.ts1)
                        self._peer_due_ns[i] = msg.tc1
                else:
                    self._dispatch_in(msg, i, self.sim_t)
        return self._held_answered_ns >= upto_ns

    def _drop_hold(self) -> None:
        """The held peer left: what it sent meanwhile is handled now; no peer is held any more."""
        i, self._hold = self._hold, None
        for chunk in self._held_chunks:
            for msg in self._parse(self.links[i], chunk, self.sim_t):
                if not lockstep.is_reply(msg):
                    self._dispatch_in(msg, i, self.sim_t)
        self._held_chunks.clear()

    def _send_to(self, link_index: int, msg) -> None:
        """One message to one link, past the fault layer (the lockstep barrier's own traffic)."""
        keep_signing_clock(self.encoder)
        self.encoder.send(msg)
        self.links[link_index].write(self._capture.buf)
        self.links[link_index].flush()

    # ------------------------------------------------------------------ time
    def _advance(self, now_v: float) -> None:
        lag = now_v - self.sim_t
        if lag <= 0:
            return
        step = max(self.cfg.physics_step_s, lag / CATCH_UP_MAX_STEPS)
        while self.sim_t < now_v - 1e-12:
            dt = min(step, now_v - self.sim_t)
            t = self.sim_t + dt
            while self._overrides and self._overrides[0] <= t:
                self._overrides.pop(0)
                self.events("fault_override", t, mode=self.vehicle.fl.override_mode, previous=self.vehicle.mode)
                self.vehicle.pilot_set_mode(self.vehicle.fl.override_mode, t)
            self.vehicle.step(dt, t)
            self.sim_t = t
            for msg in self.vehicle.take_outbox():  # e.g. a fence breach's STATUSTEXT
                self.send(msg, t)
            if self.faults is not None:
                self.faults.update(t)
            self._emit_due(t)
        if self.sim_t >= self._next_summary_s:
            self._next_summary_s = self.sim_t + SUMMARY_EVERY_S
            self._summarise_bad_input()

    def _emit_due(self, t: float) -> None:
        built: dict[int, object] = {}
        for i in range(len(self.links) or 1):
            for msg_id, rate in self.vehicle.link_rates(i).items():
                key = (i, msg_id)
                if rate != self._sched_rate.get(key):
                    self._sched_rate[key] = rate
                    self._next_due[key] = t
                if rate <= 0 or self._next_due[key] > t + 1e-9:
                    continue
                period = 1.0 / rate
                nd = self._next_due[key] + period
                self._next_due[key] = nd if nd > t else t + period
                if msg_id not in built:
                    built[msg_id] = self.vehicle.build(msg_id, t)
                self.send(built[msg_id], t, link_index=i)

    def _wait(self, now_v: float) -> None:
        candidates = [d for (i, m), d in self._next_due.items() if self.vehicle.link_rates(i).get(m, 0) > 0]
        if self.faults is not None and self.faults.next_due_s() is not None:
            candidates.append(self.faults.next_due_s())
        if self._overrides:
            candidates.append(self._overrides[0])
        next_v = min(candidates) if candidates else now_v + 1.0
        timeout = min(MAX_SLEEP_WALL_S, max(MIN_SLEEP_WALL_S, (next_v - now_v) / self.cfg.speedup))
        fds = [link.fileno() for link in self.links]
        # (a link without a descriptor, e.g. a tcpin peer gone: sleep; a socket closed under us: poll next time)
        wait_readable(fds if None not in fds else [], timeout)

    # ------------------------------------------------------------------ out
    def send(self, msg, t: float, link_index: int | None = None) -> None:
        """Pack once (signed if a key is set) and write to every link (or just ``link_index``),
        through the fault layer."""
        if msg is None:
            return
        keep_signing_clock(self.encoder)
        try:
            self.encoder.send(msg)
        except (struct.error, TypeError, ValueError, OverflowError) as e:
            # a reply built from a field the client chose out of range: never crash over it
            self._bad("unsendable_reply", t, self.links[0], detail=f"{msg.get_type()}: {e}")
            return
        buf = self._capture.buf
        self.counters["messages_out"] += 1
        for i, link in enumerate(self.links):
            if link_index is not None and i != link_index:
                continue
            if self.faults is None:
                link.write(buf)
            else:
                for frame in self.faults.outgoing(i, buf, t):
                    link.write(frame)

    def _release_held(self, now_v: float) -> None:
        if self.faults is None:
            return
        for h in self.faults.due(now_v):
            if h.direction == "out":
                self.links[h.link_index].write(h.item)
            else:
                self._dispatch(h.item, now_v, h.link_index)

    # ------------------------------------------------------------------ in
    def _receive(self, now_v: float) -> None:
        for i, link in enumerate(self.links):
            if i == self._hold:  # lockstep: the peer one tick behind, handled at its answer (_take_held)
                self._held_chunks.extend(link.read_chunks())
                continue
            for chunk in link.read_chunks():
                for msg in self._parse(link, chunk, now_v):
                    if self.cfg.lockstep is not None and lockstep.is_reply(msg):
                        self._tick_replies.add((i, msg.ts1))  # the barrier's, past the fault layer
                        self._peer_due_ns[i] = msg.tc1
                    else:
                        self._dispatch_in(msg, i, now_v)

    def _dispatch_in(self, msg, link_index: int, now_v: float) -> None:
        """An incoming message, through the fault layer."""
        if self.faults is None:
            self._dispatch(msg, now_v, link_index)
        else:
            for m in self.faults.incoming(link_index, msg, now_v):
                self._dispatch(m, now_v, link_index)

    def _parse(self, link: Link, chunk: bytes, now_v: float) -> list:
        try:
            msgs = link.parser.parse_buffer(chunk) or []
        except Exception as e:  # noqa: BLE001 - robust parsing should never raise; if it does, resync
            self.counters["parser_errors"] += 1
            reset_parser(link.parser)
            self._bad("parser_exception", now_v, link, detail=type(e).__name__)
            return []
        if link.is_udp and link.parser.buf_len() > 0:
            # A datagram carries whole frames: leftovers are a truncated frame. Dropping them here
            # keeps a fragment from swallowing the next datagram's good frames.
            self._bad("truncated_frame", now_v, link)
            reset_parser(link.parser)
        good = []
        for m in msgs:
            t = m.get_type()
            if t == "BAD_DATA":
                self._bad(_classify(m.reason), now_v, link)
            elif t.startswith("UNKNOWN_"):
                self.counters["unknown_msgid"] += 1
            else:
                good.append(m)
        return good

    def _bad(self, kind: str, now_v: float, link: Link, detail: str | None = None) -> None:
        n = self.bad_frames.get(kind, 0) + 1
        self.bad_frames[kind] = n
        if n == 1:  # the first of each kind at once, then periodic summaries
            extra = {"detail": detail} if detail else {}
            self.events("bad_input", now_v, kind=kind, link=link.url, **extra)

    def _summarise_bad_input(self) -> None:
        total = sum(self.bad_frames.values())
        if total != self._bad_reported:
            self._bad_reported = total
            self.events("bad_input_summary", self.sim_t, counts=dict(self.bad_frames))

    def _dispatch(self, msg, now_v: float, link_index: int | None = None) -> None:
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if src == (self.vehicle.cfg.sysid, self.vehicle.cfg.compid):
            self.counters["own_echo"] += 1  # our own frames looped back (e.g. a UDP broadcast)
            return
        self.counters["messages_in"] += 1
        if msg.get_type() == "HEARTBEAT" and src not in self.peers:
            self.peers.add(src)
            self.events("peer", now_v, sysid=src[0], compid=src[1], type=msg.type)
        self.vehicle.current_link = link_index  # SET_MESSAGE_INTERVAL acts on the link it came in on
        try:
            replies = self.vehicle.handle(msg, now_v)
        except (ValueError, TypeError, OverflowError, KeyError, IndexError, AttributeError) as e:
            # a well-formed frame with values the vehicle cannot take (e.g. NaN where an int goes)
            self._bad("unusable_message", now_v, self.links[0], detail=f"{msg.get_type()}: {type(e).__name__}")
            return
        for r in replies:
            self.send(r, now_v)

    # ------------------------------------------------------------------ stats
    def stats(self) -> dict:
        s = {"vehicle_time_s": round(self.sim_t, 3), **self.counters,
             "max_loop_gap_wall_ms": round(self.max_loop_gap_ms, 1),
             "bad_frames": dict(self.bad_frames),
             "vehicle": dict(self.vehicle.counters)}
        if self.cfg.signing_key is not None:
            s["signing"] = [signing_counts(link.conn) for link in self.links]
        if self.faults is not None:
            s["faults"] = self.faults.counters.as_dict()
        if self.vehicle.cfg.faults.nak_commands:
            s["nak_commands"] = [command_name(c) for c in self.vehicle.cfg.faults.nak_commands]
        return s


def _classify(reason: str) -> str:
    r = reason.lower()
    if "signature" in r:
        return "bad_signature_or_unsigned"
    if "prefix" in r:
        return "bad_prefix"
    if "crc" in r:
        return "bad_crc"
    if "length" in r:
        return "bad_length"
    if "incompat" in r:
        return "bad_flags"
    return "bad_frame"
