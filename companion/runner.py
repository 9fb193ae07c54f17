"""The companion's flight: connect, check, arm, take off, fly the policy, end; with its failsafes.

Single-threaded: every wait is a loop of :meth:`Companion.spin`, which reads both links, keeps
the 1 Hz HEARTBEAT and the setpoint stream going, retries pending commands, watches the
failsafes and takes due decisions. So nothing ever blocks the stream or the failsafes.

Its control state (CONNECT, PREPARE, TO_START, MISSION, LINK_LOST, RESUMING, PASSIVE, ENDING,
DONE) is one :class:`companion.control_state.ControlState`, changed only by its transition
functions; docs/companion.md has the table.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from companion import autopilot as ap
from companion import lockstep
from companion.clock import VehicleClock, WallClock
from companion.commands import CommandsMixin, Pending
from companion.control_state import ControlState, State
from companion.core import grid
from companion.decision import DecisionTable
from companion.episode_resume import EpisodeRecords
from companion.flight_log import FlightLog
from companion.flight_stages import FlightStagesMixin
from companion.flight_summary import FlightSummaryMixin
from companion.geofence import Geofence
from companion.input_counters import InputCounters
from companion.link import Link
from companion.link_failsafe import LinkFailsafeMixin
from companion.mavlink import mavlink
from companion.readiness import Readiness
from companion.ruav_state import RuavTracker
from companion.waiting import wait_readable

POSITION_ONLY_MASK = (
    mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)
TIMESTAMPED = ("LOCAL_POSITION_NED", "ATTITUDE", "GLOBAL_POSITION_INT", "SYSTEM_TIME")
FRESH_REPORT_WINDOW_S = 0.5  # a report received this close before a decision time counts as "at" it
MAX_EVENTS_PER_KIND = 50
CATCH_UP_PERIODS = 3  # setpoint periods a late stream may make up at once
POLL_READS = 40  # socket reads per link per loop pass
LOCKSTEP_IDLE_WALL_S = 0.1  # lockstep: the periodic work runs after this long without a tick ...
LOCKSTEP_TICK_WALL_S = 5.0  # ... or, once a tick has begun, only after this long without its end
# (D) A wait gives up when vehicle time has stood still this long: the autopilot (or the simulated
# vehicle) is silent, so no vehicle-time limit could ever end it (docs/companion.md, "Wall time").
AUTOPILOT_SILENT_WALL_S = 10.0


class Interrupted(Exception):
    def __init__(self, signame: str):
        super().__init__(signame)
        self.signame = signame


@dataclass
class Options:
    sysid: int = 191
    compid: int = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER
    setpoint_rate_hz: float = 15.0  # vehicle time; >= 10 Hz
    position_rate_hz: float = 20.0
    connect_timeout_s: float = 30.0  # wall
    ruav_wait_s: float = 30.0  # wall
    arrive_tol_m: float = 0.5
    decision_grace_s: float = 0.5  # vehicle: how long a decision waits for the reports at its time
    prestream_s: float = 1.5  # vehicle: PX4 wants > 1 s of setpoints before OFFBOARD
    ready_timeout_s: float = 120.0  # vehicle: how long to wait for the autopilot's readiness to arm
    # Lockstep (companion.lockstep): answer the vehicle's TIMESYNC ticks, read the rUAV link only
    # at a tick; the ticks are vehicle time too.
    lockstep: bool = False


@dataclass
class Vehicle:
    sysid: int | None = None
    compid: int = 1
    flavour: str | None = None
    custom_mode: int = 0
    armed: bool = False
    hb_v: float | None = None  # vehicle time of the latest autopilot HEARTBEAT
    # A HEARTBEAT carries no timestamp: it is stamped with the next one (after a silence the newest
    # timestamp received is from before it, and would make it look old).
    hb_unstamped: bool = False
    hb_count: int = 0
    hb_lost: bool = False  # no HEARTBEAT for failsafe.heartbeat_timeout_s (observed; the state says what we do)
    pos: tuple[float, float, float] | None = None
    vel: tuple[float, float, float] = (0.0, 0.0, 0.0)
    pos_ms: int = 0
    landed_state: int = 0
    params: dict = field(default_factory=dict)
    param_types: dict = field(default_factory=dict)  # MAV_PARAM_TYPE of each (companion/autopilot_params)


class Companion(CommandsMixin, LinkFailsafeMixin, FlightStagesMixin, FlightSummaryMixin):
    """The companion process's state and loop; its commands (companion.commands) and link/takeover
    failsafes (companion.link_failsafe) are mixins on the same state."""

    def __init__(self, mission, policy, ap_link: Link, ruav_link: Link | None, log: FlightLog,
                 opts: Options | None = None, say=None, wall: WallClock | None = None):
        self.m = mission
        self.wall = wall or WallClock()  # the one wall clock (tests pass a ManualClock)
        self.opts = opts or Options()
        self.ap_link = ap_link
        self.ruav_link = ruav_link
        self.log = log
        self.say = say or (lambda s: None)
        self.fence = Geofence.for_mission(mission)
        self.table = DecisionTable(mission, policy.q, self.fence)
        self.clock = VehicleClock(wall=self.wall.now)
        # What our own HEARTBEAT and the answers' round trips (command ACKs, PARAM_VALUEs) are timed
        # by: wall time, which also runs when the link is dead; in lockstep vehicle time, so that a
        # run is the same whatever the machine's load (docs/companion.md, "Wall time").
        self.timer = self.clock.now if self.opts.lockstep else self.wall.now
        self._answer_due = None  # lockstep: the tick handled, answered at the next spin (after our reaction)
        self._tick_request = None  # lockstep: the vehicle's TIMESYNC request not answered yet
        self._last_tick_ns: int | None = None  # ... and the last one answered
        if self.opts.lockstep:
            self.ap_link.cork()  # a tick's frames and its answer in one datagram (flushed by _send_answer)
        self.v = Vehicle()
        f = mission.failsafe
        self.ruavs = RuavTracker(mission.deployment.ruav_system_ids, mission.battery.capacity_wh,
                                 mission.battery.reserve_wh, f.ruav_telemetry_timeout_s)
        self.ruav_ids = set(mission.deployment.ruav_system_ids)
        self.stop_signal: str | None = None
        self._event_counts: dict[str, int] = {}
        self.control = ControlState(log=self.event)
        self.fallback_watch: dict | None = None  # a mode change may still be PX4's fallback (link_failsafe)
        self.guided = None  # ModeSpec, once the flavour is known
        self.stream_sp: tuple[float, float, float] | None = None
        self.next_sp_v = 0.0
        self.sp_sent = 0
        self.last_sp_v: float | None = None
        self.max_sp_gap_v = 0.0  # longest pause of the stream during the mission (vehicle s)
        self.sp_first_v: float | None = None
        self.sp_first_wall = 0.0
        self.sp_last_v = 0.0
        self.sp_last_wall = 0.0
        self.mission_sp = 0  # setpoints sent during the mission (the rate's numerator)
        self.next_hb_wall = 0.0
        self.pending: dict[int, Pending] = {}
        # episode
        self.start_cell: int | None = None
        self.cell: int | None = None
        self.t0_v: float | None = None
        self.t0_ms: int | None = None
        self.k = 0
        self.next_ep_start_v = 0.0
        self.latencies_us: list[float] = []
        self.decisions = 0
        self.completed = False
        self.failure: str | None = None
        # counters of ignored input
        self.ignored = {"unknown_system": 0, "second_autopilot": 0, "invalid_battery": 0, "stale_timestamp": 0,
                        "other_system": 0}
        self._seen_unknown: set[int] = set()
        self._seen_second_ap: set[int] = set()
        self._last_bad_frames = 0  # malformed frames so far (companion/input_counters; unknown ids apart)
        self.input_counts = InputCounters()
        self.readiness = Readiness()
        self.episodes = EpisodeRecords(mission.deployment.ruav_system_ids)  # a running episode to resume

    # ------------------------------------------------------------------ events

    def event(self, kind: str, **detail) -> None:
        n = self._event_counts.get(kind, 0) + 1
        self._event_counts[kind] = n
        if n > MAX_EVENTS_PER_KIND and kind != "control_state":
            return  # counted, but hostile input must not flood the log (every transition is logged)
        t = self.clock.now() if self.clock.valid else None
        self.log.event(kind, t, **detail)
        # (failsafe_params: the full list is for the log; each difference is said on its own)
        if kind not in ("ruav_invalid_battery", "unknown_system", "bad_frames", "unknown_messages", "failsafe_params"):
            self.say(f"[{'-' if t is None else f'{t:9.2f}'}] {kind} {detail if detail else ''}".rstrip())

    # ------------------------------------------------------------------ receive

    def on_autopilot_message(self, msg, wall: float) -> None:
        src = msg.get_srcSystem()
        mtype = msg.get_type()
        if src == self.opts.sysid:
            return
        if self.opts.lockstep and lockstep.is_request(msg):
            if msg.ts1 == self._last_tick_ns:  # asked again (our answer was late or lost): answer, nothing else
                self.ap_link.send(lockstep.reply(msg, lockstep.tick_ns(self.clock.now())))
                return
            if self._answer_due is not None and msg.ts1 == self._answer_due.ts1:
                return  # handled; the answer goes out once we have reacted to it
            self._tick_request = msg  # answered by the next spin, after our reaction to this tick
            if msg.ts1 >= 0 and self.clock.update_ms(msg.ts1 // 1_000_000, wall):
                self._stamp_heartbeat()  # the tick's time is vehicle time too (it moves in a telemetry blackout)
            return
        if src in self.ruav_ids:
            self.on_ruav_message(msg, wall)
            return
        if self.v.sysid is None:
            if mtype == "HEARTBEAT" and ap.flavour_of(msg) is not None:
                self._lock_vehicle(msg)
            return
        if src != self.v.sysid:
            self.ignored["other_system"] += 1  # e.g. a ground station on the same link
            if mtype == "HEARTBEAT" and ap.flavour_of(msg) is not None:
                self.ignored["second_autopilot"] += 1
                if src not in self._seen_second_ap:
                    self._seen_second_ap.add(src)
                    self.event("second_autopilot_ignored", sysid=src, autopilot=int(msg.autopilot))
            return
        if mtype == "HEARTBEAT":
            if msg.get_srcComponent() != self.v.compid or ap.flavour_of(msg) != self.v.flavour:
                return  # e.g. a camera/gimbal of the same system
            self._heartbeat(msg)
        elif mtype in TIMESTAMPED:
            if msg.get_srcComponent() != self.v.compid:
                return  # another component's clock (a camera, a gimbal) is not the autopilot's
            if not self.clock.update_ms(msg.time_boot_ms, wall):
                self.ignored["stale_timestamp"] += 1
                return
            self._stamp_heartbeat()
            if mtype == "LOCAL_POSITION_NED" and msg.time_boot_ms >= self.v.pos_ms:
                vals = (msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz)
                if all(math.isfinite(x) for x in vals):
                    self.v.pos = (msg.x, msg.y, msg.z)
                    self.v.vel = (msg.vx, msg.vy, msg.vz)
                    self.v.pos_ms = msg.time_boot_ms
        elif mtype == "COMMAND_ACK":
            self._handle_ack(msg)
        elif mtype == "EXTENDED_SYS_STATE":
            self.v.landed_state = msg.landed_state
        elif mtype == "PARAM_VALUE":
            self.v.params[msg.param_id] = msg.param_value
            self.v.param_types[msg.param_id] = msg.param_type
            self._param_value(msg)
        elif mtype == "SYS_STATUS":
            self.readiness.on_sys_status(msg)  # companion/readiness
        elif mtype == "STATUSTEXT":
            self.readiness.on_text(msg.text)
            self.event("autopilot_text", severity=int(msg.severity), text=str(msg.text)[:50])

    def _lock_vehicle(self, hb) -> None:
        self.v.sysid = hb.get_srcSystem()
        self.v.compid = hb.get_srcComponent()
        self.v.flavour = ap.flavour_of(hb)
        self.guided = ap.guided_mode(self.v.flavour)
        self.event("autopilot_found", sysid=self.v.sysid, compid=self.v.compid, flavour=self.v.flavour)
        self._heartbeat(hb)

    def _heartbeat(self, hb) -> None:
        v = self.v
        v.hb_count += 1
        v.armed = ap.is_armed(hb)
        v.custom_mode = hb.custom_mode
        if not self.clock.valid:
            return  # no vehicle time yet: loss detection starts with the first timestamp
        now = self.clock.now()
        silent_s = self._autopilot_silent_s()
        prev_v, v.hb_v, v.hb_unstamped = v.hb_v, now, True
        # the link was silent longer than the heartbeat timeout (we may not have ticked meanwhile)
        timeout = self.m.failsafe.heartbeat_timeout_s
        gap = prev_v is not None and (now - prev_v > timeout or silent_s > timeout)
        if v.hb_lost:
            v.hb_lost = False
            self._watch_for_fallback(now)
            self._link_regained()
            return
        if not self.control.flying:
            return
        if not v.armed:
            self._pilot_override("disarmed")
        elif not ap.in_mode(v.flavour, v.custom_mode, self.guided):
            if self.control.in_control:
                self._mode_changed(now, gap, silent_s)
        else:
            # sent after the newest vehicle timestamp received before it (in-order delivery)
            self._saw_in_control(self.clock.last_vehicle_s)

    def _stamp_heartbeat(self) -> None:
        if self.v.hb_unstamped and self.clock.now() > self.v.hb_v:
            self.v.hb_v, self.v.hb_unstamped = self.clock.now(), False

    def _autopilot_silent_s(self) -> float:
        """Free-running: wall seconds since vehicle time last moved, i.e. since the autopilot's last
        timestamp (the only measure of a dead link, which has no vehicle clock; at 1x it is the
        vehicle time missed, at a speed-up less). In lockstep always 0: the vehicle's ticks keep
        vehicle time moving through a telemetry blackout."""
        return 0.0 if self.opts.lockstep else self.clock.silent_wall_s(self.wall.now())

    def on_ruav_message(self, msg, wall: float) -> None:
        src = msg.get_srcSystem()
        mtype = msg.get_type()
        if src not in self.ruav_ids:
            self.ignored["unknown_system"] += 1
            if src not in self._seen_unknown and len(self._seen_unknown) < 20:
                self._seen_unknown.add(src)
                self.event("unknown_system", sysid=src, message=mtype)
            return
        if mtype in ("NAMED_VALUE_INT", "NAMED_VALUE_FLOAT") and self.episodes.on_message(src, msg):
            return  # the rUAVs' episode record (companion/episode_resume)
        now = self.clock.now()
        if mtype == "BATTERY_STATUS":
            r, ev = self.ruavs.battery_status(src, msg, now, wall)
            if ev == "ruav_invalid_battery":
                self.ignored["invalid_battery"] += 1
                self.event(ev, sysid=src, energy_consumed=_num(msg.energy_consumed),
                           battery_remaining=_num(msg.battery_remaining))
            elif ev == "ruav_left":
                self.event("ruav_left", sysid=src, battery_wh=round(r.battery_wh, 3),
                           t_episode_s=None if self.t0_v is None else round(now - self.t0_v, 3))
            elif ev == "ruav_telemetry_restored":
                self.event(ev, sysid=src)
            if self.control.stage is State.MISSION and ev is None:
                self._decision_tick(now, wall)  # this may be the report a due decision waits for
        elif mtype == "NAMED_VALUE_FLOAT" and msg.name == "LEFT_S":
            r = self.ruavs.left_time(src, msg.value)
            if r is not None and r.left_s is not None and self._event_counts.get(f"left_s_{src}") is None:
                self._event_counts[f"left_s_{src}"] = 1
                self.log.record("ruav_left_time", sysid=src, left_s=r.left_s)

    # ------------------------------------------------------------------ send

    def _send_ap(self, msg) -> None:
        self.ap_link.send(msg)

    def _heartbeat_out(self, wall: float) -> None:
        if wall < self.next_hb_wall:
            return
        self.next_hb_wall = wall + 1.0
        hb = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID,
                                               0, 0, mavlink.MAV_STATE_ACTIVE, 3)
        self.ap_link.send(hb)
        if self.ruav_link is not None:
            self.ruav_link.send(hb)

    def may_command(self) -> bool:
        return self.control.may_command and self.v.sysid is not None

    def send_setpoint(self, sp, now_v: float) -> None:
        if not self.fence.contains(*sp):
            safe, _ = self.fence.clamp(*sp)
            self.event("geofence_clamp", requested=list(sp), sent=list(safe))
            sp = safe
        msg = mavlink.MAVLink_set_position_target_local_ned_message(
            int(now_v * 1000) & 0xFFFFFFFF, self.v.sysid, self.v.compid, mavlink.MAV_FRAME_LOCAL_NED,
            POSITION_ONLY_MASK, sp[0], sp[1], sp[2], 0, 0, 0, 0, 0, 0, 0, 0)
        self._send_ap(msg)
        self.sp_sent += 1
        pause_s = self._stream_pause_s(now_v) if self.control.flying else None
        if pause_s is not None:
            # our own stream paused (this process was not scheduled, or we stopped during a link
            # loss): long enough for PX4's COM_OF_LOSS_T fallback
            self._watch_for_fallback(now_v)
            self.event("setpoint_stream_paused", pause_s=round(pause_s, 3))
        if self.control.stage is State.MISSION:
            # the rate is measured over the mission (from the first decision's setpoint on)
            if self.sp_first_v is None:
                self.sp_first_v, self.sp_first_wall = now_v, self.wall.now()
            else:
                self.max_sp_gap_v = max(self.max_sp_gap_v, now_v - self.last_sp_v)
            self.mission_sp += 1
            self.sp_last_v, self.sp_last_wall = now_v, self.wall.now()
        self.last_sp_v = now_v

    def stream(self, now_v: float) -> None:
        if self.stream_sp is None or not self.control.streams or self.v.sysid is None:
            return
        if now_v >= self.next_sp_v:
            self.send_setpoint(self.stream_sp, now_v)
            period = 1.0 / self.opts.setpoint_rate_hz
            # Stay on a fixed vehicle-time grid: late sends are made up by the next ones (so the
            # average rate holds when the process is scheduled late, as on a loaded machine at a
            # high speed-up), but a backlog of more than CATCH_UP_PERIODS (a stall) is dropped.
            self.next_sp_v += period
            if self.next_sp_v < now_v - CATCH_UP_PERIODS * period:
                self.next_sp_v = now_v

    def _send_ep_start(self, now_v: float) -> None:
        if self.t0_ms is None or now_v < self.next_ep_start_v:
            return
        self.next_ep_start_v = now_v + 1.0
        msg = mavlink.MAVLink_named_value_int_message(self.t0_ms, b"EP_START", 1)
        (self.ruav_link or self.ap_link).send(msg)

    # ------------------------------------------------------------------ the loop

    def spin(self, max_wall_s: float = 0.01) -> None:
        if self.stop_signal:
            raise Interrupted(self.stop_signal)
        if self.opts.lockstep:
            self._spin_tick()
            return
        # Vehicle time moves only with the autopilot's timestamps, so nothing is due before the
        # next message: sleep until one comes (or max_wall_s, for our HEARTBEAT and the retries).
        wait_readable((self.ap_link.fileno(), self.ruav_link.fileno() if self.ruav_link else None),
                      max_wall_s, self.wall.sleep, idle_s=0.002)
        clock = self.wall.now
        # A due setpoint goes out before a backlog of input is worked through (after this process
        # was not scheduled for a while, the input waiting can take milliseconds to parse), and the
        # reads per pass are bounded so that streaming and input interleave.
        self.stream(self.clock.now())
        for msg in self.ap_link.poll(POLL_READS):
            self.on_autopilot_message(msg, clock())
        if self.ruav_link is not None:
            for msg in self.ruav_link.poll(POLL_READS):
                self.on_ruav_message(msg, clock())  # stamped when parsed: the latency starts here
        self.tick(clock())

    def _spin_tick(self) -> None:
        """Lockstep: one whole tick of the vehicle per call. The tick's telemetry as it comes, up to
        its TIMESYNC request; then every rUAV report waiting (the emulator answered this tick before
        we were asked); then the periodic work. The answer goes out at the next call, after whatever
        the flight did about the tick (a command, a mode change), so the vehicle sees that within the
        tick. So every wait's condition is looked at between ticks only, and a run is the same
        whatever the machine's load. Without a tick for
        LOCKSTEP_IDLE_WALL_S (a vehicle not started yet) the periodic work runs anyway (our
        HEARTBEAT, the wall-clock timeouts), but never in the middle of a tick."""
        clock = self.wall.now
        self._send_answer()  # the last tick's: whatever we did about it (a command, a setpoint) went first
        fd = self.ap_link.fileno()
        start, handled = clock(), 0
        while self._tick_request is None:
            if self.stop_signal:
                raise Interrupted(self.stop_signal)
            idle_s = LOCKSTEP_IDLE_WALL_S if handled == 0 else LOCKSTEP_TICK_WALL_S
            if clock() - start > idle_s:
                break
            wait_readable((fd,), 0.01, self.wall.sleep, idle_s=0.002)
            # one read (one datagram: a tick's telemetry ends with its request) at a time, so that
            # the next tick's, already waiting (the vehicle runs a tick ahead of us), stays unread
            while self._tick_request is None and (msgs := self.ap_link.poll(1)):
                for msg in msgs:
                    handled += 1
                    self.on_autopilot_message(msg, clock())
        if self._tick_request is not None and self.ruav_link is not None:
            for _ in range(1000):
                msgs = self.ruav_link.poll(POLL_READS)
                for msg in msgs:
                    self.on_ruav_message(msg, clock())
                if not msgs:
                    break
        self.stream(self.clock.now())
        self.tick(clock())
        if self._tick_request is not None:
            self._answer_due, self._tick_request = self._tick_request, None
        else:
            self.ap_link.flush()  # no tick (a vehicle not started yet): our HEARTBEAT goes out all the same

    def _send_answer(self) -> None:
        if self._answer_due is not None:
            self.ap_link.send(lockstep.reply(self._answer_due, lockstep.tick_ns(self.clock.now())))
            self._last_tick_ns = self._answer_due.ts1
            self._answer_due = None
        self.ap_link.flush()

    def leave_lockstep(self) -> None:
        """Tell a lockstep vehicle not to wait for us any more (we are exiting)."""
        if self.opts.lockstep:
            self._send_answer()
            self.ap_link.send(lockstep.goodbye())
            self.ap_link.flush(uncork=True)

    def tick(self, wall: float) -> None:
        mono = self.timer()
        self._heartbeat_out(mono)
        now = self.clock.now()
        self._check_link(now)
        self._retry_commands(mono)
        for kind, detail in self.input_counts.update(self.ap_link, self.ruav_link):  # companion/input_counters
            self.event(kind, detail=detail)
        self._last_bad_frames = self.input_counts.malformed
        if self.t0_v is not None:
            for r in self.ruavs.check_stale(now):
                self.event("ruav_telemetry_stale", sysid=r.sysid,
                           silent_s=None if r.last_report_v is None else round(now - r.last_report_v, 3),
                           detail="counts as gone (level 0)")
            self._send_ep_start(now)
        if self.control.state is State.RESUMING:
            self._resume_tick(now)
        if self.control.stage is State.MISSION:
            self._decision_tick(now, wall)
        self.stream(now)

    def wait_for(self, pred, what: str, vehicle_s: float | None = None, reply_s: float | None = None) -> None:
        """Spin until ``pred()``. Limits: ``vehicle_s`` of vehicle time; ``reply_s`` on the companion's
        timer (an answer's round trip, timed like a command's ACK); and always the autopilot's
        silence: vehicle time standing still for AUTOPILOT_SILENT_WALL_S of wall time (a dead link
        or vehicle has no clock that could end the wait)."""
        v0 = self.clock.now()
        r0 = self.timer()
        w0 = self.wall.now()
        while not pred():
            self.spin()
            if vehicle_s is not None and self.clock.valid and self.clock.now() - v0 > vehicle_s:
                raise ap.FlightError(f"timed out after {vehicle_s:g} s (vehicle time) waiting for {what}")
            if reply_s is not None and self.timer() - r0 > reply_s:
                raise ap.FlightError(f"no answer within {reply_s:g} s waiting for {what}")
            w = self.wall.now()
            silent_s = self.clock.silent_wall_s(w) if self.clock.valid else w - w0
            if silent_s > AUTOPILOT_SILENT_WALL_S and w - w0 > AUTOPILOT_SILENT_WALL_S:
                raise ap.FlightError(f"the autopilot fell silent (vehicle time stood still for "
                                     f"{AUTOPILOT_SILENT_WALL_S:g} s of wall time) waiting for {what}")
            if self.control.passive:
                raise ap.FlightError(f"gave up waiting for {what}: the companion is passive")

    # ------------------------------------------------------------------ failsafes

    # ------------------------------------------------------------------ decisions

    def _decision_tick(self, now: float, wall: float) -> None:
        # Decision k belongs to vehicle time t0 + k*T. It is taken as soon as every live rUAV's report
        # for that time has arrived (received within FRESH_REPORT_WINDOW_S of it: the emulator
        # reports at t0 + whole seconds), or at the latest decision_grace_s after it.
        due = self.t0_v + self.k * self.m.step_s
        if now < due - FRESH_REPORT_WINDOW_S:
            return
        need = [r for r in self.ruavs.ruavs if not r.gone and not r.stale]
        fresh = all(r.last_report_v is not None and r.last_report_v >= due - FRESH_REPORT_WINDOW_S for r in need)
        if fresh:
            self._decide(now, max((r.last_report_wall for r in need), default=wall), "reports")
        elif now >= due + self.opts.decision_grace_s:
            self._decide(now, wall, "deadline")

    def _decide(self, now: float, trigger_wall: float, how: str) -> None:
        rs = self.ruavs.ruavs
        levels = [self.table.level(r.battery_wh, self.ruavs.live(r)) for r in rs]
        d = self.table.decide(self.cell, levels)
        sending = self.control.sends_decisions and self.v.sysid is not None
        if sending:
            self.stream_sp = d.setpoint_ned
            self.next_sp_v = now
            self.stream(now)
            latency_us = (self.wall.now() - trigger_wall) * 1e6
            self.latencies_us.append(latency_us)
        else:
            latency_us = None
        self.cell = d.target_cell
        self.log.decision({
            "k": self.k, "t_vehicle_s": round(now, 4), "t_episode_s": round(now - self.t0_v, 4),
            "state": d.state, "cell": d.cell, "levels": list(levels), "action": d.action,
            "action_name": grid.ACTION_NAMES[d.action], "target_cell": d.target_cell,
            "setpoint_ned": [round(x, 3) for x in d.setpoint_ned], "sent": sending,
            "batteries_wh": [None if r.battery_wh is None else round(r.battery_wh, 3) for r in rs],
            "live": [self.ruavs.live(r) for r in rs], "trigger": how,
            # wall time: not in a lockstep log, which is the same byte for byte at any machine load
            **({} if self.opts.lockstep else {"latency_us": None if latency_us is None else round(latency_us, 1)}),
            "bad_frames": self._last_bad_frames,
        })
        self.decisions += 1
        self.k += 1


def _num(x):
    return x if isinstance(x, (int, float)) else None
