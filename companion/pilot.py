"""One autopilot under the companion: its link, what it reports, its control state and failsafes,
its commands, its pre-flight steps and its setpoint stream.

A :class:`Pilot` owns its state; the controller (companion.controller) reads it and asks for things
through its methods. Every wait is a loop of the controller's ``spin`` (handed in as ``spin``),
which reads every link, keeps the HEARTBEAT and the setpoint stream going, retries pending commands,
watches the failsafes and takes due decisions: nothing ever blocks the stream or the failsafes.

Its control state (CONNECT, PREPARE, TO_START, MISSION, LINK_LOST, RESUMING, PASSIVE, ENDING,
DONE) is one :class:`companion.control_state.ControlState`; what it does when its link or its
control of the vehicle changes is one row of the failsafe table (companion.failsafe_table), carried
out by :meth:`Pilot.react`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

from companion import autopilot as ap
from companion import autopilot_params, landing, lockstep, preflight
from companion.clock import VehicleClock
from companion.commands import CommandQueue, Pending
from companion.control_state import BACK_TO_STAGE, ControlState, Resume, State
from companion.core.errors import UserError
from companion.failsafe_table import FAILSAFE_TABLE, Condition, Reaction
from companion.geofence import Geofence
from companion.link import Link
from companion.mavlink import command_name, mavlink, result_name
from companion.readiness import Readiness

POSITION_ONLY_MASK = (
    mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)
TIMESTAMPED = ("LOCAL_POSITION_NED", "ATTITUDE", "GLOBAL_POSITION_INT", "SYSTEM_TIME")
CATCH_UP_PERIODS = 3  # setpoint periods a late stream may make up at once
# (D) A wait gives up when vehicle time has stood still this long: the autopilot (or the simulated
# vehicle) is silent, so no vehicle-time limit could ever end it (docs/companion.md, "Wall time").
AUTOPILOT_SILENT_WALL_S = 10.0
RESEND_EFFECT_S = 3.0  # vehicle: how long a refused resend's effect may take to show (a takeoff: 0.5 m up)
STREAM_PAUSE_S = 1.0  # vehicle: a setpoint pause this long lets PX4 leave OFFBOARD (COM_OF_LOSS_T default)
# (D) After our stream resumes (from a pause or a link loss) PX4 may still report a fallback it
# decided before our setpoints reached it again. The watch for it ends once this many HEARTBEATs
# sent after the resume (by the vehicle timestamp received just before them) showed the vehicle
# still in OFFBOARD/GUIDED; in any case after FALLBACK_WATCH_MAX_S vehicle seconds. Counting
# HEARTBEATs rather than timing a window keeps it at about 2 vehicle s at any speed-up.
FALLBACK_WATCH_HEARTBEATS = 2
FALLBACK_WATCH_MAX_S = 5.0
MODE_CONFIRM_S = 5.0  # vehicle: an acknowledged mode change not shown by a HEARTBEAT within this failed
FAILSAFE_TEXT = "failsafe activated"  # PX4's STATUSTEXT when its failsafe engages (companion.failsafe_table)


@dataclass
class Vehicle:
    """What the autopilot last reported."""

    sysid: int | None = None
    compid: int = 1
    flavour: str | None = None
    custom_mode: int = 0
    armed: bool = False
    system_status: int = 0  # the HEARTBEAT's MAV_STATE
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
    failsafe_text_v: float | None = None  # vehicle time of the latest "Failsafe activated" STATUSTEXT
    params: dict = field(default_factory=dict)
    param_types: dict = field(default_factory=dict)  # MAV_PARAM_TYPE of each (companion/autopilot_params)


@dataclass
class StreamStats:
    """The setpoint stream, for the summary; the rate is measured over the mission."""

    sent: int = 0
    mission: int = 0  # setpoints sent during the mission (the rate's numerator)
    first_v: float | None = None
    first_wall: float = 0.0
    last_v: float = 0.0
    last_wall: float = 0.0
    max_gap_v: float = 0.0  # longest pause of the stream during the mission (vehicle s)


class Pilot:
    """One autopilot. ``event(kind, **detail)`` logs; ``spin()`` runs the companion's loop once."""

    def __init__(self, mission, opts, link: Link, clock: VehicleClock, wall, timer: Callable[[], float],
                 fence: Geofence, event: Callable[..., None], spin: Callable[[], None]):
        self.m = mission
        self.opts = opts
        self.link = link
        self.clock = clock
        self.wall = wall
        self.timer = timer
        self.fence = fence
        self.event = event
        self.spin = spin
        self.v = Vehicle()
        self.control = ControlState(log=event)
        self.commands = CommandQueue(opts.sysid, mission.failsafe, link.send,
                                     lambda: (self.v.sysid, self.v.compid), timer)
        self.readiness = Readiness()
        self.guided: ap.ModeSpec | None = None  # once the flavour is known
        self.ignored = {"second_autopilot": 0, "stale_timestamp": 0, "other_system": 0}
        self._seen_second_ap: set[int] = set()
        self.stream_sp: tuple[float, float, float] | None = None
        self.next_sp_v = 0.0
        self.last_sp_v: float | None = None
        self.stats = StreamStats()
        self.fallback_watch: dict | None = None  # a mode change may still be PX4's fallback
        self.quiet_since_v: float | None = None  # start of the latest pause of our stream or gap of the link
        self.lost_at: float | None = None  # the companion's timer when the HEARTBEAT was last lost
        self.pre_arm: preflight.PreArm | None = None  # what the checks before arming found
        # the autopilot's messages of a loop pass, for an exchange that waits on them (companion.preflight)
        self._collecting = False
        self._inbox: list = []
        # lockstep: the vehicle's TIMESYNC request not answered yet, the tick handled (answered at
        # the next spin, after our reaction), and the last one answered
        self.tick_request = None
        self._answer_due = None
        self._last_tick_ns: int | None = None
        if opts.lockstep:
            link.cork()  # a tick's frames and its answer in one datagram (flushed by answer_tick)

    # ------------------------------------------------------------------ receive

    def on_message(self, msg, wall: float) -> None:
        """A message from the autopilot's link (the controller has taken the rUAVs' own)."""
        src = msg.get_srcSystem()
        mtype = msg.get_type()
        if self.opts.lockstep and lockstep.is_request(msg):
            self._on_tick_request(msg, wall)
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
        if self._collecting:
            self._inbox.append(msg)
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
            self.commands.on_ack(msg)
        elif mtype == "EXTENDED_SYS_STATE":
            self.v.landed_state = msg.landed_state
        elif mtype == "PARAM_VALUE":
            self.v.params[msg.param_id] = msg.param_value
            self.v.param_types[msg.param_id] = msg.param_type
            self.commands.on_param_value(msg)
        elif mtype == "SYS_STATUS":
            self.readiness.on_sys_status(msg)
        elif mtype == "STATUSTEXT":
            self.readiness.on_text(msg.text)
            if FAILSAFE_TEXT in str(msg.text).lower() and self.clock.valid:
                self.v.failsafe_text_v = self.clock.now()
            self.event("autopilot_text", severity=int(msg.severity), text=str(msg.text)[:50])

    def _on_tick_request(self, msg, wall: float) -> None:
        if msg.ts1 == self._last_tick_ns:  # asked again (our answer was late or lost): answer, nothing else
            self.link.send(lockstep.reply(msg, lockstep.tick_ns(self.clock.now())))
            return
        if self._answer_due is not None and msg.ts1 == self._answer_due.ts1:
            return  # handled; the answer goes out once we have reacted to it
        self.tick_request = msg  # answered by the next spin, after our reaction to this tick
        if msg.ts1 >= 0 and self.clock.update_ms(msg.ts1 // 1_000_000, wall):
            self._stamp_heartbeat()  # the tick's time is vehicle time too (it moves in a telemetry blackout)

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
        v.system_status = hb.system_status
        if not self.clock.valid:
            # no vehicle time yet: stamped with the first timestamp, from which loss detection runs
            # (a link lost before the second HEARTBEAT is seen as fast as any other)
            v.hb_unstamped = True
            return
        now = self.clock.now()
        silent_s = self.autopilot_silent_s()
        prev_v, v.hb_v, v.hb_unstamped = v.hb_v, now, True
        # the link was silent longer than the heartbeat timeout (we may not have ticked meanwhile)
        timeout = self.m.failsafe.heartbeat_timeout_s
        gap = prev_v is not None and (now - prev_v > timeout or silent_s > timeout)
        if gap:
            self.quiet_since_v = prev_v
        if v.hb_lost:
            v.hb_lost = False
            self._watch_for_fallback(now)
            self._link_regained()
            return
        if not self.control.flying:
            return
        if not v.armed:
            self.react(Condition.DISARMED, "disarmed")
        elif not ap.in_mode(v.flavour, v.custom_mode, self.guided):
            if self.control.in_control:
                self._mode_changed(now, gap, silent_s)
        else:
            # sent after the newest vehicle timestamp received before it (in-order delivery)
            self._saw_in_control(self.clock.last_vehicle_s)

    def _stamp_heartbeat(self) -> None:
        if self.v.hb_unstamped and (self.v.hb_v is None or self.clock.now() > self.v.hb_v):
            self.v.hb_v, self.v.hb_unstamped = self.clock.now(), False

    def autopilot_silent_s(self) -> float:
        """Free-running: wall seconds since vehicle time last moved, i.e. since the autopilot's last
        timestamp (the only measure of a dead link, which has no vehicle clock; at 1x it is the
        vehicle time missed, at a speed-up less). In lockstep always 0: the vehicle's ticks keep
        vehicle time moving through a telemetry blackout."""
        return 0.0 if self.opts.lockstep else self.clock.silent_wall_s(self.wall.now())

    # ------------------------------------------------------------------ the failsafe table

    def react(self, condition: Condition, reason: str, **detail) -> None:
        """Carry out the failsafe table's row for ``condition`` (companion.failsafe_table)."""
        row = FAILSAFE_TABLE[condition]
        r = row.reaction
        if r is Reaction.STOP_COMMANDING:
            self.lost_at = self.timer()
            if self.control.state not in (State.PASSIVE, State.DONE):
                self.control.go(State.LINK_LOST, reason)
            self.event(row.event, **detail)
        elif r is Reaction.BACK_TO_STAGE:
            self.control.go(BACK_TO_STAGE, reason)
            self.event(row.event, **detail)
        elif r is Reaction.RESUME:
            self.control.go(State.RESUMING, reason, resume=Resume())
            self.event(row.event, **detail)
        elif r is Reaction.PASSIVE:
            self.control.go(State.PASSIVE, reason, cause="failsafe_passive")
            self.stream_sp = None
            self.event(row.event, reason=reason, **detail)
        else:
            self.control.go(State.PASSIVE, reason, cause="pilot_override")
            self.stream_sp = None
            self.event(row.event, reason=reason, **detail)

    def failsafe_reported(self, since_v: float | None) -> bool:
        """Does PX4 report a failsafe: its HEARTBEAT's system_status CRITICAL now, or a "Failsafe
        activated" STATUSTEXT at or after ``since_v`` (the start of the pause or gap)?"""
        if self.v.armed and self.v.system_status == mavlink.MAV_STATE_CRITICAL:
            return True
        t = self.v.failsafe_text_v
        return t is not None and (since_v is None or t >= since_v)

    def _mode_changed(self, now: float, gap: bool, silent_s: float) -> None:
        """The HEARTBEAT shows the vehicle out of OFFBOARD/GUIDED while we were in control."""
        v = self.v
        mode = ap.mode_name(v.flavour, v.custom_mode)
        paused_now = self.stream_pause_s(now, silent_s) is not None
        if paused_now:
            self.quiet_since_v = self.last_sp_v
        watching = self._fallback_watch_active(now)
        fallback_mode = ap.is_setpoint_loss_fallback(v.flavour, v.custom_mode)
        if gap and not fallback_mode:
            self.event("failsafe_mode_lost", mode=mode, reason="heartbeat gap before it")
            self.react(Condition.OTHER_MODE_AFTER_LOSS, f"vehicle left {self.guided.name} during the link loss for "
                       f"{mode}, not the autopilot's setpoint-loss fallback: someone else has the vehicle", mode=mode)
        elif (gap or paused_now or watching) and fallback_mode and self.failsafe_reported(self.quiet_since_v):
            # (D) Into PX4's fallback mode after a link gap, or during or just after a pause of our
            # stream, and PX4 reports a failsafe: its own setpoint-loss fallback (COM_OF_LOSS_T).
            why = ("heartbeat gap before it" if gap else "our setpoint stream is paused" if paused_now
                   else "our setpoint stream only just resumed")
            self.event("failsafe_mode_lost", mode=mode, reason=why)
            self._fallback_taken(mode)
        else:
            unreported = " (no failsafe reported by the autopilot)" if fallback_mode and (gap or paused_now
                                                                                         or watching) else ""
            self.react(Condition.MODE_CHANGED, f"mode changed to {mode}{unreported}")

    def _fallback_taken(self, mode: str) -> None:
        if self.m.failsafe.resume_after_link_loss:
            self.react(Condition.FALLBACK_REPORTED, f"{mode} is the autopilot's setpoint-loss fallback",
                       mode=mode, link_stable_s=self.m.failsafe.link_stable_s)
        else:
            self.react(Condition.FALLBACK_REPORTED_NO_RESUME, f"vehicle left {self.guided.name} during the link loss "
                       f"(now {mode}) and failsafe.resume_after_link_loss is false", mode=mode)

    def stream_pause_s(self, now: float, silent_s: float = 0.0) -> float | None:
        """Vehicle seconds since our last setpoint, if that is long enough for PX4's COM_OF_LOSS_T
        fallback; else None. ``silent_s``: how long the autopilot has been silent (free-running, in
        wall time): the stream, clocked by its timestamps, stood still as long."""
        if self.last_sp_v is None:
            return None
        pause = max(now - self.last_sp_v, silent_s)
        return pause if pause > STREAM_PAUSE_S else None

    def _watch_for_fallback(self, now: float) -> None:
        """Our setpoints flow again (after a pause or a link loss): start (or restart) the watch."""
        self.fallback_watch = {"from_v": now, "seen": 0}

    def _saw_in_control(self, stamp_v: float) -> None:
        """A HEARTBEAT showed the vehicle in OFFBOARD/GUIDED, sent at about vehicle time ``stamp_v``."""
        w = self.fallback_watch
        if w is not None and stamp_v > w["from_v"]:
            w["seen"] += 1

    def _fallback_watch_active(self, now: float) -> bool:
        """Could a mode change now still be a fallback decided before our stream resumed? (A watch
        that is over is dropped.)"""
        w = self.fallback_watch
        if w is None:
            return False
        if w["seen"] >= FALLBACK_WATCH_HEARTBEATS or now - w["from_v"] > FALLBACK_WATCH_MAX_S:
            self.fallback_watch = None
            return False
        return True

    def check_link(self, now: float) -> None:
        """HEARTBEAT lost: none for failsafe.heartbeat_timeout_s of vehicle time; or, free-running,
        vehicle time itself stood still that long in wall time (no message from the autopilot at
        all: a dead link has no vehicle clock). In lockstep the vehicle's ticks keep vehicle time
        moving through a telemetry blackout, so vehicle time alone decides."""
        if self.v.hb_v is None or self.v.hb_lost:
            return
        timeout = self.m.failsafe.heartbeat_timeout_s
        age = now - self.v.hb_v
        silent_s = self.autopilot_silent_s()
        if age > timeout or silent_s > timeout:
            self.v.hb_lost = True
            self.quiet_since_v = self.v.hb_v
            why = f"no HEARTBEAT for {age:.3f} s" if age > timeout else f"no message for {silent_s:.3f} s (wall)"
            self.react(Condition.HEARTBEAT_LOST, why, heartbeat_age_s=round(age, 3), detail="stopped commanding",
                       **({} if age > timeout else {"silent_wall_s": round(silent_s, 3)}))

    def _link_regained(self) -> None:
        v = self.v
        mode = ap.mode_name(v.flavour, v.custom_mode)
        if self.control.state is not State.LINK_LOST:  # PASSIVE: for ever, whatever the link does
            self.event("heartbeat_regained", mode=mode, armed=v.armed)
            return
        if not self.control.flying:
            self.react(Condition.LINK_BACK_NOT_FLYING, "HEARTBEAT back (not flying under our command)",
                       mode=mode, armed=v.armed)
            return
        if v.armed and ap.in_mode(v.flavour, v.custom_mode, self.guided):
            self.react(Condition.LINK_BACK_IN_CONTROL, f"HEARTBEAT back, still armed in {mode}", mode=mode,
                       detail="still in control; resuming the setpoint stream")
            return
        if not v.armed:
            self.react(Condition.LINK_BACK_DISARMED, "disarmed during the link loss", mode=mode)
            return
        if not ap.is_setpoint_loss_fallback(v.flavour, v.custom_mode):
            # Not the autopilot's own reaction to our silence (PX4: Position/Altitude/Hold): a pilot
            # or another failsafe (RTL, LAND, a battery failsafe) chose it. Never switch back.
            self.react(Condition.OTHER_MODE_AFTER_LOSS, f"vehicle left {self.guided.name} during the link loss for "
                       f"{mode}, not the autopilot's setpoint-loss fallback: someone else has the vehicle", mode=mode)
        elif not self.failsafe_reported(self.quiet_since_v):
            self.react(Condition.MODE_CHANGED, f"mode changed to {mode} during the link loss "
                       "(no failsafe reported by the autopilot)")
        else:
            self._fallback_taken(mode)

    def resume_tick(self, now: float) -> None:
        """RESUMING: once the link has been stable, re-enter OFFBOARD/GUIDED and see it confirmed."""
        r = self.control.resume
        if r.since_v is None:
            if self.v.hb_unstamped:
                return  # the link is up from the HEARTBEAT's vehicle time: the next timestamp
            r.since_v = self.v.hb_v
        if r.pending is None:
            need = self.m.failsafe.link_stable_s
            if self.v.flavour == ap.PX4:
                need = max(need, self.opts.prestream_s)  # the stream (sent meanwhile) must precede OFFBOARD
            if now - r.since_v >= need:
                r.pending = self.commands.start_command(mavlink.MAV_CMD_DO_SET_MODE,
                                                        mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                                        self.guided.param2, self.guided.param3)
            return
        p = r.pending
        if not p.done:
            return
        if p.timed_out or p.result != mavlink.MAV_RESULT_ACCEPTED:
            self.react(Condition.REENTRY_FAILED, f"re-entering {self.guided.name} failed: "
                       f"{'no ACK' if p.timed_out else result_name(p.result)}")
            return
        if ap.in_mode(self.v.flavour, self.v.custom_mode, self.guided) and self.v.armed:
            self.react(Condition.REENTERED, f"{self.guided.name} re-entered", mode=self.guided.name,
                       detail="re-entered after the link loss")
            return
        if r.acked_v is None:
            r.acked_v = now
        elif now - r.acked_v > MODE_CONFIRM_S:
            self.react(Condition.REENTRY_FAILED, f"{self.guided.name} acknowledged but not reported by HEARTBEAT")

    # ------------------------------------------------------------------ send

    @property
    def may_command(self) -> bool:
        return self.control.may_command and self.v.sysid is not None

    @property
    def takes_decisions(self) -> bool:
        """Does a decision go to this vehicle now (MISSION, or RESUMING: PX4 wants the stream first)?"""
        return self.control.sends_decisions and self.v.sysid is not None

    def send(self, msg) -> None:
        self.link.send(msg)

    def collect_during_spin(self) -> list:
        """One pass of the companion's loop; the autopilot's messages it received (an exchange's
        answers: GPS_GLOBAL_ORIGIN, the mission protocol's, PARAM_VALUE)."""
        self._collecting = True
        try:
            self.spin()
        finally:
            self._collecting = False
        got, self._inbox = self._inbox, []
        return got

    def use_fence(self, fence: Geofence) -> None:
        """The setpoint clamp of a geographic mission, once the EKF origin has placed its grid."""
        self.fence = fence

    def send_setpoint(self, sp, now_v: float) -> None:
        if not self.fence.contains(*sp):
            safe, _ = self.fence.clamp(*sp)
            self.event("geofence_clamp", requested=list(sp), sent=list(safe))
            sp = safe
        msg = mavlink.MAVLink_set_position_target_local_ned_message(
            int(now_v * 1000) & 0xFFFFFFFF, self.v.sysid, self.v.compid, mavlink.MAV_FRAME_LOCAL_NED,
            POSITION_ONLY_MASK, sp[0], sp[1], sp[2], 0, 0, 0, 0, 0, 0, 0, 0)
        self.send(msg)
        s = self.stats
        s.sent += 1
        pause_s = self.stream_pause_s(now_v) if self.control.flying else None
        if pause_s is not None:
            # our own stream paused (this process was not scheduled, or we stopped during a link
            # loss): long enough for PX4's COM_OF_LOSS_T fallback
            self.quiet_since_v = self.last_sp_v
            self._watch_for_fallback(now_v)
            self.event("setpoint_stream_paused", pause_s=round(pause_s, 3))
        if self.control.stage is State.MISSION:
            # the rate is measured over the mission (from the first decision's setpoint on)
            if s.first_v is None:
                s.first_v, s.first_wall = now_v, self.wall.now()
            else:
                s.max_gap_v = max(s.max_gap_v, now_v - self.last_sp_v)
            s.mission += 1
            s.last_v, s.last_wall = now_v, self.wall.now()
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

    def fly_to(self, setpoint: tuple[float, float, float], now_v: float) -> None:
        """Stream ``setpoint`` from now on, the first one at once (a decision's target)."""
        self.stream_sp = setpoint
        self.next_sp_v = now_v
        self.stream(now_v)

    def start_streaming(self, setpoint: tuple[float, float, float]) -> None:
        """Stream the start cell's setpoint from now on (PX4 wants the stream before OFFBOARD)."""
        self.stream_sp = setpoint
        self.next_sp_v = self.clock.now()

    # ------------------------------------------------------------------ lockstep

    def answer_tick(self) -> None:
        """Answer the tick handled last (whatever we did about it went out first), and flush."""
        if self._answer_due is not None:
            self.link.send(lockstep.reply(self._answer_due, lockstep.tick_ns(self.clock.now())))
            self._last_tick_ns = self._answer_due.ts1
            self._answer_due = None
        self.link.flush()

    def tick_handled(self) -> None:
        """The pending tick request is handled: answer it at the next :meth:`answer_tick`."""
        self._answer_due, self.tick_request = self.tick_request, None

    def leave_lockstep(self) -> None:
        """Tell a lockstep vehicle not to wait for us any more (we are exiting)."""
        if self.opts.lockstep:
            self.answer_tick()
            self.link.send(lockstep.goodbye())
            self.link.flush(uncork=True)

    # ------------------------------------------------------------------ commands

    def tick(self, now: float, mono: float) -> None:
        """The periodic failsafe work: the link's loss, the command resends."""
        self.check_link(now)
        self.commands.retry(mono, self.control.may_command)

    def start_command(self, cmd: int, *params: float) -> Pending:
        return self.commands.start_command(cmd, *params, send_now=self.control.state is not State.LINK_LOST)

    def start_param_set(self, name: str, value: float) -> Pending:
        return self.commands.start_param_set(name, value, send_now=self.control.state is not State.LINK_LOST)

    def check_result(self, p: Pending, what: str) -> int:
        return self.commands.check_result(p, what)

    def command(self, cmd: int, *params: float, what: str = "", done=None) -> int:
        """Send a COMMAND_LONG, wait for its ACK (bounded retries); raise on refusal or silence.
        ``done()``: the command's effect, seen in the telemetry (armed, the new mode): if every ACK
        was lost but the vehicle shows it, the command was taken (event ``command_ack_lost``); on
        a lossy link the ACKs and the resends can all be lost while the command itself got through."""
        p = self.start_command(cmd, *params)
        while not p.done:
            self.spin()
            self._raise_if_link_lost(what or command_name(cmd))
        if p.timed_out and done is not None and done():
            self.event("command_ack_lost", command=command_name(cmd), attempts=p.attempts,
                       detail="no COMMAND_ACK, but the vehicle shows the command done")
            return mavlink.MAV_RESULT_ACCEPTED
        if (not p.timed_out and p.result != mavlink.MAV_RESULT_ACCEPTED and p.attempts > 1 and done is not None
                and self._effect_shows(done)):
            # A resend can be refused because an earlier attempt, whose ACK was lost, was taken:
            # ArduCopter answers a second NAV_TAKEOFF with FAILED once the first has lifted it off.
            self.event("command_resend_refused", command=command_name(cmd), attempts=p.attempts,
                       result=result_name(p.result), detail="an earlier attempt was taken: the vehicle shows it")
            return mavlink.MAV_RESULT_ACCEPTED
        return self.check_result(p, what)

    def _effect_shows(self, done) -> bool:
        """Does the telemetry show ``done()`` within RESEND_EFFECT_S of vehicle time (an effect can
        trail the refusal of a resend: a takeoff shows as climbing a moment later)?"""
        try:
            self.wait_for(done, "the effect of a refused resend", vehicle_s=RESEND_EFFECT_S)
        except ap.FlightError:
            return False
        return True

    def set_mode(self, spec: ap.ModeSpec, confirm_vehicle_s: float = 5.0) -> None:
        """DO_SET_MODE, then wait until the HEARTBEAT shows it; a refusal is reported, not retried."""
        try:
            self.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                         spec.param2, spec.param3, what=f"mode change to {spec.name}",
                         done=lambda: ap.in_mode(self.v.flavour, self.v.custom_mode, spec))
        except ap.CommandRefused as e:
            self.event("mode_change_refused", mode=spec.name, detail=str(e))
            raise
        self.wait_for(lambda: ap.in_mode(self.v.flavour, self.v.custom_mode, spec),
                      f"HEARTBEAT to show mode {spec.name}", vehicle_s=confirm_vehicle_s)

    def set_param(self, name: str, value: float) -> None:
        """PARAM_SET, resent until PARAM_VALUE confirms it; unconfirmed is logged, not fatal."""
        p = self.start_param_set(name, value)
        while not p.done:
            self.spin()
            self._raise_if_link_lost(f"PARAM_SET {name}")
        if p.timed_out:
            self.event("param_set_unconfirmed", param=name)

    def read_params(self, names, timeout_s: float | None = None) -> dict[str, float | None]:
        """The named parameters' values (None: no PARAM_VALUE, i.e. not on this autopilot), asked
        ``command_retries + 1`` times at most, each round waiting ``command_timeout_s`` (a round trip,
        timed like a command's ACK)."""
        f = self.m.failsafe
        names = list(dict.fromkeys(names))
        v = self.v
        for name in names:
            v.params.pop(name, None)
        wait_s = f.command_timeout_s if timeout_s is None else timeout_s
        for _ in range(f.command_retries + 1):
            missing = [n for n in names if n not in v.params]
            if not missing:
                break
            for n in missing:
                if self.control.state is not State.LINK_LOST:  # nothing but our HEARTBEAT while lost
                    self.send(mavlink.MAVLink_param_request_read_message(v.sysid, v.compid, n.encode(), -1))
            try:
                self.wait_for(lambda: all(n in v.params for n in names), f"PARAM_VALUE {missing}", reply_s=wait_s)
            except ap.LinkLost:
                raise
            except ap.FlightError:
                continue
        return {n: (autopilot_params.decode(v.flavour, v.params[n], v.param_types.get(n)) if n in v.params else None)
                for n in names}

    def write_param(self, name: str, value: float, ptype: int = mavlink.MAV_PARAM_TYPE_REAL32) -> float | None:
        """PARAM_SET, resent until a PARAM_VALUE answers; the value the autopilot reports back (None:
        no answer)."""
        f = self.m.failsafe
        v = self.v
        for _ in range(f.command_retries + 1):
            v.params.pop(name, None)
            if self.control.state is not State.LINK_LOST:  # nothing but our HEARTBEAT while lost
                self.send(mavlink.MAVLink_param_set_message(v.sysid, v.compid, name.encode(),
                                                            autopilot_params.encode(v.flavour, value, ptype),
                                                            ptype))
            try:
                self.wait_for(lambda: name in v.params, f"PARAM_VALUE {name}", reply_s=f.command_timeout_s)
            except ap.LinkLost:
                raise
            except ap.FlightError:
                continue
            return autopilot_params.decode(v.flavour, v.params[name], v.param_types.get(name))
        return None

    # ------------------------------------------------------------------ waits

    def wait_for(self, pred, what: str, vehicle_s: float | None = None, reply_s: float | None = None) -> None:
        """Spin until ``pred()``. Limits: ``vehicle_s`` of vehicle time; ``reply_s`` on the companion's
        timer (an answer's round trip, timed like a command's ACK); the link: a wait outside the
        decision loop ends as soon as the HEARTBEAT is lost (ap.LinkLost), as the decision loop
        stops commanding then; and always the autopilot's silence: vehicle time standing still for
        AUTOPILOT_SILENT_WALL_S of wall time (a dead link or vehicle has no clock that could end the
        wait)."""
        v0 = self.clock.now()
        r0 = self.timer()
        w0 = self.wall.now()
        while not pred():
            self.spin()
            self._raise_if_link_lost(what)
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

    def link_lost_window_s(self) -> float:
        """(D) How long a wait outside the flight stays in LINK_LOST before it gives up: the window
        a command's resends cover (``command_retries + 1`` times ``command_timeout_s``), so that a
        HEARTBEAT or two lost on a lossy link does not fail the flight, and a dead link ends it in
        seconds rather than at AUTOPILOT_SILENT_WALL_S."""
        f = self.m.failsafe
        return (f.command_retries + 1) * f.command_timeout_s

    def _raise_if_link_lost(self, what: str) -> None:
        """Outside the flight stages (PREPARE, ENDING) a link lost for :meth:`link_lost_window_s`
        ends the wait; in TO_START and MISSION the pilot waits for the link as the decision loop does."""
        if (self.control.state is State.LINK_LOST and not self.control.flying and self.lost_at is not None
                and self.timer() - self.lost_at > self.link_lost_window_s()):
            raise ap.LinkLost(f"the autopilot's HEARTBEAT was lost (failsafe.heartbeat_timeout_s "
                              f"{self.m.failsafe.heartbeat_timeout_s:g} s) and did not come back within "
                              f"{self.link_lost_window_s():g} s while waiting for {what}; stopped commanding")

    # ------------------------------------------------------------------ the flight's steps

    def wait_for_heartbeat(self) -> None:
        url = self.link.url
        w0 = self.wall.now()
        while self.v.sysid is None:
            self.spin()
            if self.wall.now() - w0 > self.opts.connect_timeout_s:
                raise UserError(f"--autopilot {url}: no PX4/ArduPilot HEARTBEAT within "
                                f"{self.opts.connect_timeout_s:g} s (check the URL: udpin:0.0.0.0:14540 for "
                                f"PX4 SITL, tcp:127.0.0.1:5760 for ArduPilot SITL)")

    def _report_check(self, check: preflight.Check) -> None:
        self.event("preflight_check", check=check.name, status=check.status, why=check.why)

    def _begin_prepare(self) -> None:
        """PREPARE: the telemetry the flight needs, at its rates."""
        self.control.go(State.PREPARE)
        for msg_id, rate in ((mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, self.opts.position_rate_hz),
                             (mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 2.0),
                             (mavlink.MAVLINK_MSG_ID_SYS_STATUS, 1.0)):
            try:
                self.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / rate,
                             what=f"SET_MESSAGE_INTERVAL {msg_id}")
            except ap.LinkLost:
                raise
            except ap.FlightError as e:
                self.event("message_interval_failed", message_id=msg_id, detail=str(e))

    def check_before_arming(self, report) -> preflight.PreArm:
        """The pre-arm checks without a flight (tuav preflight): every check reported, none stops."""
        self._begin_prepare()
        self.pre_arm = preflight.run_pre_arm(self, report, stop_on_fail=False)
        return self.pre_arm

    def prepare(self) -> bool:
        """Before arming: the telemetry we need, the pre-arm checks (companion.preflight: readiness,
        the EKF origin, the mission's limits, the failsafe settings, the fence), a local position.
        Whether the vehicle is already airborne (and armed)."""
        self._begin_prepare()
        # readiness, the EKF origin, the limits, the failsafe settings, the fence (companion.preflight)
        self.pre_arm = preflight.run_pre_arm(self, self._report_check, stop_on_fail=True)
        self.wait_for(lambda: self.v.pos is not None, "LOCAL_POSITION_NED from the autopilot", vehicle_s=10.0)
        airborne = self.v.armed and -self.v.pos[2] > 1.0
        if airborne:
            self.event("already_airborne", altitude_m=round(-self.v.pos[2], 2))
        return airborne

    def take_off(self, alt: float, airborne: bool) -> None:
        """Arm and take off to ``alt`` m (ArduCopter in GUIDED, PX4 by its takeoff mode), unless airborne."""
        fl = self.v.flavour
        if fl == ap.ARDUPILOT and not ap.in_mode(fl, self.v.custom_mode, self.guided):
            self.set_mode(self.guided)  # ArduCopter takes off in GUIDED
        if fl == ap.PX4 and not airborne:
            self.set_param("MIS_TAKEOFF_ALT", alt)
        if not self.v.armed:
            self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, what="arm", done=lambda: self.v.armed)
            self.wait_for(lambda: self.v.armed, "HEARTBEAT to show armed", vehicle_s=5.0)
            self.event("armed")
        if not airborne:
            z0 = -self.v.pos[2]
            self.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, float("nan"), float("nan"), float("nan"),
                         ap.takeoff_altitude_param(fl, alt), what="takeoff",
                         done=lambda: -self.v.pos[2] > z0 + 0.5)  # climbing: the takeoff was taken
            self.event("takeoff", altitude_m=alt)
            self._wait_takeoff(alt)
            self._check_not_taken_over()

    def _wait_takeoff(self, alt: float) -> None:
        state = {"still_v": None}

        def done() -> bool:
            z, vz = -self.v.pos[2], self.v.vel[2]
            if z >= 0.9 * alt:
                return True
            if z >= 1.0 and abs(vz) < 0.1:  # takeoff finished at the autopilot's own altitude
                if state["still_v"] is None:
                    state["still_v"] = self.clock.now()
                return self.clock.now() - state["still_v"] > 1.0
            state["still_v"] = None
            return False
        self.wait_for(done, f"takeoff to {alt:g} m", vehicle_s=120.0)

    def _check_not_taken_over(self) -> None:
        """After our takeoff the vehicle is in GUIDED (ArduCopter) or AUTO.TAKEOFF/LOITER (PX4); any
        other mode or a disarm means someone else took over: never switch back, give up."""
        fl, mode = self.v.flavour, self.v.custom_mode
        ok = (ap.in_mode(fl, mode, self.guided) if fl == ap.ARDUPILOT
              else ap.in_mode(fl, mode, ap.px4_mode("AUTO", "LOITER"))
              or ap.in_mode(fl, mode, ap.px4_mode("AUTO", "TAKEOFF")) or ap.in_mode(fl, mode, self.guided))
        if not ok or not self.v.armed:
            name = ap.mode_name(fl, mode) if self.v.armed else "disarmed"
            self.react(Condition.TAKEN_OVER_IN_TAKEOFF, f"{name} during the takeoff",
                       detail="not taking the vehicle back")
            raise ap.FlightError(f"the vehicle was taken over during the takeoff ({name}); not switching back")

    def take_control(self, start_cell: int) -> None:
        """Enter OFFBOARD/GUIDED (after PX4's pre-stream) over the stream started by
        :meth:`start_streaming`; then the vehicle is ours."""
        fl = self.v.flavour
        if fl == ap.PX4:
            v0 = self.clock.now()
            self.wait_for(lambda: self.clock.now() - v0 >= self.opts.prestream_s, "setpoint pre-stream")
        if not ap.in_mode(fl, self.v.custom_mode, self.guided):
            self.set_mode(self.guided)
        self.confirm_control(start_cell)

    def confirm_control(self, start_cell: int) -> None:
        """OFFBOARD/GUIDED is confirmed: the vehicle is ours (TO_START)."""
        self.control.go(State.TO_START)
        self.event("in_control", mode=self.guided.name, start_cell=start_cell)

    def fly_to_start(self, setpoint, budget_v: float, what: str) -> None:
        """Wait until the vehicle is within ``opts.arrive_tol_m`` of ``setpoint`` (streamed already)."""
        tol = self.opts.arrive_tol_m

        def arrived() -> bool:
            x, y, z = self.v.pos
            return math.hypot(x - setpoint[0], y - setpoint[1]) <= tol and abs(z - setpoint[2]) <= tol
        self.wait_for(lambda: self.control.passive or arrived(), what, vehicle_s=budget_v)
        if self.control.passive:
            raise ap.FlightError("pilot took over before the start cell was reached")

    def start_mission(self) -> None:
        self.control.go(State.MISSION)

    def end(self) -> bool:
        """Land or hold (``deployment.on_end``), if the vehicle is still ours; whether it was seen
        on the ground."""
        in_control = self.control.in_control and self.may_command
        self.control.go(State.ENDING)  # our own mode change below is no pilot override
        self.stream_sp = None
        if not in_control:
            self.event("end_without_control", detail="not commanding the vehicle (passive, link lost or resuming)")
            return False
        fl = self.v.flavour
        if self.m.deployment.on_end == "hold":
            if fl == ap.PX4:
                self.set_mode(ap.hold_mode(fl))
            self.event("holding",
                       detail="ArduCopter GUIDED holds the last setpoint" if fl == ap.ARDUPILOT else "AUTO.LOITER")
            return False
        if fl == ap.PX4:
            self.command(mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, float("nan"), float("nan"), float("nan"), float("nan"),
                         what="land")
        else:
            self.set_mode(ap.land_mode(fl))
        limit_v = self._land_limit_vehicle_s()
        self.event("landing", limit_vehicle_s=round(limit_v, 1))
        try:
            self.wait_for(lambda: not self.v.armed or self.v.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND,
                          "the vehicle to land", vehicle_s=limit_v)
            self.event("landed")
            return True
        except ap.LinkLost as e:
            self.event("landing_unconfirmed", detail=str(e))  # the vehicle lands by itself; we stop waiting
        except ap.FlightError:
            self.event("landing_unconfirmed", detail=f"not on the ground after {limit_v:.0f} vehicle s")
        return False

    def _land_limit_vehicle_s(self) -> float:
        name = landing.DESCENT_PARAM[self.v.flavour][0]
        speed = landing.descent_speed_m_s(self.v.flavour, self.read_params([name]))
        altitude = -self.v.pos[2] if self.v.pos is not None else 0.0
        return landing.land_limit_vehicle_s(altitude, speed)

    def done(self) -> None:
        self.control.go(State.DONE)
