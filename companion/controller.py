"""The companion's flight: connect, prepare, fly to the start cell, the mission's decisions, the end.

One :class:`Controller` holds what the flight shares: the vehicle clock, the rUAVs' telemetry, the
policy (its decision table), the decision every ``T`` seconds of vehicle time, the flight log and
the summary. Each autopilot is a :class:`companion.pilot.Pilot`, which owns its link, its state
machine, its failsafes, its commands and its setpoint stream; one charger is one pilot. The
vehicle clock runs on that pilot's timestamps (in lockstep on its ticks).

Single-threaded: every wait is a loop of :meth:`Controller.spin`, which reads every link, keeps
the 1 Hz HEARTBEAT and the setpoint stream going, retries pending commands, watches the failsafes
and takes due decisions. So nothing ever blocks the stream or the failsafes.
"""

from __future__ import annotations

import gc
import math
from dataclasses import dataclass

from companion import autopilot as ap
from companion import episode_resume, lockstep, preflight
from companion.clock import VehicleClock, WallClock
from companion.control_state import State
from companion.core import grid
from companion.core.errors import UserError
from companion.decision import DecisionTable
from companion.episode_resume import EpisodeRecords
from companion.flight_log import FlightLog
from companion.flight_summary import summarize
from companion.geofence import Geofence
from companion.input_counters import InputCounters
from companion.link import Link
from companion.mavlink import mavlink
from companion.pilot import Pilot
from companion.ruav_state import RuavTracker
from companion.waiting import wait_readable

FRESH_REPORT_WINDOW_S = 0.5  # a report received this close before a decision time counts as "at" it
MAX_EVENTS_PER_KIND = 50
POLL_READS = 40  # socket reads per link per loop pass
LOCKSTEP_IDLE_WALL_S = 0.1  # lockstep: the periodic work runs after this long without a tick ...
LOCKSTEP_TICK_WALL_S = 5.0  # ... or, once a tick has begun, only after this long without its end
# (D) The mission ends on silence only after 3 telemetry timeouts of vehicle time; a stale rUAV
# counts as level 0 (docs/model.md) from the first timeout, but a silent fleet may come back.
END_SILENCE_FACTOR = 3.0
RUAV_MISMATCH_CELLS = 0.5  # (D) an rUAV this many cell sizes from its cell's centre is reported
# Events the console does not repeat (the flight log has them): hostile input, and the full
# failsafe-parameter list (each difference is said on its own).
# failsafe-parameter list (each difference is said on its own); a user error, which the CLI says in
# one clear line.
QUIET_EVENTS = ("ruav_invalid_battery", "unknown_system", "bad_frames", "unknown_messages", "failsafe_params",
                "user_error")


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


class Controller:
    """The flight over one pilot: the rUAVs, the decisions, the log."""

    def __init__(self, mission, policy, ap_link: Link, ruav_link: Link | None, log: FlightLog,
                 opts: Options | None = None, say=None, wall: WallClock | None = None):
        self.m = mission
        self.wall = wall or WallClock()  # the one wall clock (tests pass a ManualClock)
        self.opts = opts or Options()
        self.ruav_link = ruav_link
        self.log = log
        self.say = say or (lambda s: None)
        self.q = policy.q
        # A geographic mission's grid has a place in local NED once the EKF origin is known (prepare)
        fence = None if mission.deployment.origin is not None else Geofence.for_mission(mission)
        self.table = None if fence is None else DecisionTable(mission, policy.q, fence)
        self.clock = VehicleClock(wall=self.wall.now)
        # What our own HEARTBEAT and the answers' round trips (command ACKs, PARAM_VALUEs) are timed
        # by: wall time, which also runs when the link is dead; in lockstep vehicle time, so that a
        # run is the same whatever the machine's load (docs/companion.md, "Wall time").
        self.timer = self.clock.now if self.opts.lockstep else self.wall.now
        self.event_counts: dict[str, int] = {}
        self.pilot = Pilot(mission, self.opts, ap_link, self.clock, self.wall, self.timer, fence,
                           event=self.event, spin=self.spin)
        f = mission.failsafe
        self.ruavs = RuavTracker(mission.deployment.ruav_system_ids, mission.battery.capacity_wh,
                                 mission.battery.reserve_wh, f.ruav_telemetry_timeout_s)
        self.ruav_ids = set(mission.deployment.ruav_system_ids)
        self.episodes = EpisodeRecords(mission.deployment.ruav_system_ids)  # a running episode to resume
        self.stop_signal: str | None = None
        self.next_hb_wall = 0.0
        # the episode
        self.start_cell: int | None = None
        self.cell: int | None = None
        self.t0_v: float | None = None
        self.t0_ms: int | None = None
        self.k = 0  # the next decision
        self.next_ep_start_v = 0.0
        self.latencies_us: list[float] = []
        self.decisions = 0
        self.completed = False
        self.failure: str | None = None
        # input ignored on the rUAV side (the pilot counts its own)
        self.ruav_ignored = {"unknown_system": 0, "invalid_battery": 0}
        self._seen_unknown: set[int] = set()
        self._mismatch_said: set[int] = set()
        self.last_bad_frames = 0  # malformed frames so far (companion/input_counters; unknown ids apart)
        self.input_counts = InputCounters()

    @property
    def ignored(self) -> dict[str, int]:
        """Every kind of input ignored, the rUAVs' and the autopilot's."""
        p = self.pilot.ignored
        return {"unknown_system": self.ruav_ignored["unknown_system"], "second_autopilot": p["second_autopilot"],
                "invalid_battery": self.ruav_ignored["invalid_battery"], "stale_timestamp": p["stale_timestamp"],
                "other_system": p["other_system"]}

    # ------------------------------------------------------------------ events

    def request_stop(self, signame: str) -> None:
        """A signal asks the flight to stop: the next spin raises Interrupted."""
        self.stop_signal = signame

    def fail(self, failure: str, kind: str, **detail) -> None:
        """The flight ended early: ``failure`` goes into the summary, ``kind`` into the log."""
        self.failure = failure
        self.event(kind, **detail)

    def event(self, kind: str, **detail) -> None:
        n = self.event_counts.get(kind, 0) + 1
        self.event_counts[kind] = n
        if n > MAX_EVENTS_PER_KIND and kind != "control_state":
            return  # counted, but hostile input must not flood the log (every transition is logged)
        t = self.clock.now() if self.clock.valid else None
        self.log.event(kind, t, **detail)
        if kind not in QUIET_EVENTS:
            self.say(f"[{'-' if t is None else f'{t:9.2f}'}] {kind} {detail if detail else ''}".rstrip())

    # ------------------------------------------------------------------ receive

    def on_autopilot_message(self, msg, wall: float) -> None:
        """A message from the autopilot's link: the rUAVs' own (a routed link carries them too)
        go to :meth:`on_ruav_message`, the rest to the pilot."""
        src = msg.get_srcSystem()
        if src == self.opts.sysid:
            return
        if src in self.ruav_ids and not (self.opts.lockstep and lockstep.is_request(msg)):
            self.on_ruav_message(msg, wall)
            return
        self.pilot.on_message(msg, wall)

    def on_ruav_message(self, msg, wall: float) -> None:
        src = msg.get_srcSystem()
        mtype = msg.get_type()
        if src not in self.ruav_ids:
            self.ruav_ignored["unknown_system"] += 1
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
                self.ruav_ignored["invalid_battery"] += 1
                self.event(ev, sysid=src, energy_consumed=_num(msg.energy_consumed),
                           battery_remaining=_num(msg.battery_remaining))
            elif ev == "ruav_left":
                self.event("ruav_left", sysid=src, battery_wh=round(r.battery_wh, 3),
                           t_episode_s=None if self.t0_v is None else round(now - self.t0_v, 3))
            elif ev == "ruav_telemetry_restored":
                self.event(ev, sysid=src)
            if self.pilot.control.stage is State.MISSION and ev is None:
                self._decision_tick(now, wall)  # this may be the report a due decision waits for
        elif mtype == "GLOBAL_POSITION_INT":
            self._check_ruav_position(src, msg)
        elif mtype == "NAMED_VALUE_FLOAT" and msg.name == "LEFT_S":
            r = self.ruavs.left_time(src, msg.value)
            if r is not None and r.left_s is not None and self.event_counts.get(f"left_s_{src}") is None:
                self.event_counts[f"left_s_{src}"] = 1
                self.log.record("ruav_left_time", sysid=src, left_s=r.left_s)

    def _check_ruav_position(self, sysid: int, msg) -> None:
        """An rUAV that reports where it is, compared with its cell, through the autopilot's EKF
        origin (known once the pre-arm checks asked for it): a mismatch of more than
        RUAV_MISMATCH_CELLS cells is reported once per rUAV (the grid or the rUAV is not where the
        mission says)."""
        pre = self.pilot.pre_arm
        if pre is None or pre.origin is None or self.table is None or sysid in self._mismatch_said:
            return
        i = self.m.deployment.ruav_system_ids.index(sysid)
        cell = grid.cell_index(*self.m.ruav_cells[i], self.m.grid.cols)
        north, east = grid.project_ne(pre.origin.lat_deg, pre.origin.lon_deg, msg.lat / 1e7, msg.lon / 1e7,
                                      self.pilot.v.flavour)
        sp = self.table.setpoints[cell]
        off = math.hypot(north - sp[0], east - sp[1])
        if off > RUAV_MISMATCH_CELLS * self.m.grid.cell_size_m:
            self._mismatch_said.add(sysid)
            self.event("ruav_position_mismatch", sysid=sysid, cell=cell, off_m=round(off, 2),
                       detail=f"rUAV {sysid} reports {off:.1f} m from the centre of its cell {cell}")

    # ------------------------------------------------------------------ send

    def _heartbeat_out(self, wall: float) -> None:
        if wall < self.next_hb_wall:
            return
        self.next_hb_wall = wall + 1.0
        hb = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID,
                                               0, 0, mavlink.MAV_STATE_ACTIVE, 3)
        self.pilot.send(hb)
        if self.ruav_link is not None:
            self.ruav_link.send(hb)

    def _send_ep_start(self, now_v: float) -> None:
        if self.t0_ms is None or now_v < self.next_ep_start_v:
            return
        self.next_ep_start_v = now_v + 1.0
        msg = mavlink.MAVLink_named_value_int_message(self.t0_ms, b"EP_START", 1)
        if self.ruav_link is not None:
            self.ruav_link.send(msg)
        else:
            self.pilot.send(msg)

    # ------------------------------------------------------------------ the loop

    def spin(self, max_wall_s: float = 0.01) -> None:
        if self.stop_signal:
            raise Interrupted(self.stop_signal)
        if self.opts.lockstep:
            self._spin_tick()
            return
        ap_link = self.pilot.link
        # Vehicle time moves only with the autopilot's timestamps, so nothing is due before the
        # next message: sleep until one comes (or max_wall_s, for our HEARTBEAT and the retries).
        wait_readable((ap_link.fileno(), self.ruav_link.fileno() if self.ruav_link else None),
                      max_wall_s, self.wall.sleep, idle_s=0.002)
        clock = self.wall.now
        # A due setpoint goes out before a backlog of input is worked through (after this process
        # was not scheduled for a while, the input waiting can take milliseconds to parse), and the
        # reads per pass are bounded so that streaming and input interleave.
        self.pilot.stream(self.clock.now())
        for msg in ap_link.poll(POLL_READS):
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
        whatever the machine's load. Without a tick for LOCKSTEP_IDLE_WALL_S (a vehicle not started
        yet) the periodic work runs anyway (our HEARTBEAT, the wall-clock timeouts), but never in the
        middle of a tick."""
        clock = self.wall.now
        p = self.pilot
        p.answer_tick()  # the last tick's: whatever we did about it (a command, a setpoint) went first
        fd = p.link.fileno()
        start, handled = clock(), 0
        while p.tick_request is None:
            if self.stop_signal:
                raise Interrupted(self.stop_signal)
            idle_s = LOCKSTEP_IDLE_WALL_S if handled == 0 else LOCKSTEP_TICK_WALL_S
            if clock() - start > idle_s:
                break
            wait_readable((fd,), 0.01, self.wall.sleep, idle_s=0.002)
            # one read (one datagram: a tick's telemetry ends with its request) at a time, so that
            # the next tick's, already waiting (the vehicle runs a tick ahead of us), stays unread
            while p.tick_request is None and (msgs := p.link.poll(1)):
                for msg in msgs:
                    handled += 1
                    self.on_autopilot_message(msg, clock())
        if p.tick_request is not None and self.ruav_link is not None:
            for _ in range(1000):
                msgs = self.ruav_link.poll(POLL_READS)
                for msg in msgs:
                    self.on_ruav_message(msg, clock())
                if not msgs:
                    break
        p.stream(self.clock.now())
        self.tick(clock())
        if p.tick_request is not None:
            p.tick_handled()
        else:
            p.link.flush()  # no tick (a vehicle not started yet): our HEARTBEAT goes out all the same

    def leave_lockstep(self) -> None:
        self.pilot.leave_lockstep()

    def tick(self, wall: float) -> None:
        mono = self.timer()
        self._heartbeat_out(mono)
        now = self.clock.now()
        p = self.pilot
        p.tick(now, mono)
        for kind, detail in self.input_counts.update(p.link, self.ruav_link):  # companion/input_counters
            self.event(kind, detail=detail)
        self.last_bad_frames = self.input_counts.malformed
        if self.t0_v is not None:
            for r in self.ruavs.check_stale(now):
                self.event("ruav_telemetry_stale", sysid=r.sysid,
                           silent_s=None if r.last_report_v is None else round(now - r.last_report_v, 3),
                           detail="counts as gone (level 0)")
            self._send_ep_start(now)
        if p.control.state is State.RESUMING:
            p.resume_tick(now)
        if p.control.stage is State.MISSION:
            self._decision_tick(now, wall)
        p.stream(now)

    # ------------------------------------------------------------------ the flight

    def run(self) -> None:
        self.connect()
        self.prepare()
        self.fly_to_start()
        self.fly_mission()
        self.end()

    def connect(self) -> None:
        """Heartbeats only, until the autopilot's HEARTBEAT and every rUAV's first report arrive."""
        gc.collect()  # the one full collection (~50 ms), while nothing is streaming yet
        gc.freeze()
        p = self.pilot
        self.say(f"waiting for an autopilot HEARTBEAT on {p.link.url} ...")
        p.wait_for_heartbeat()
        self.say(f"autopilot: {p.v.flavour} (system {p.v.sysid}), mode "
                 f"{ap.mode_name(p.v.flavour, p.v.custom_mode)}; waiting for the rUAVs' BATTERY_STATUS ...")
        w0 = self.wall.now()
        while not self.ruavs.all_reported():
            self.spin()
            if self.wall.now() - w0 > self.opts.ruav_wait_s:
                missing = [r.sysid for r in self.ruavs.ruavs if r.battery_wh is None]
                where = self.ruav_link.url if self.ruav_link else p.link.url
                raise UserError(f"no BATTERY_STATUS from rUAV system(s) {missing} on {where} within "
                                f"{self.opts.ruav_wait_s:g} s (deployment.ruav_system_ids, --ruav-link)")
        self.event("vehicle_checked", flavour=p.v.flavour,
                   batteries_wh=[None if r.battery_wh is None else round(r.battery_wh, 3) for r in self.ruavs.ruavs])

    def prepare(self) -> None:
        """The pilot's pre-flight steps and takeoff, the start cell, OFFBOARD/GUIDED: the vehicle ours."""
        p = self.pilot
        airborne = p.prepare()
        if self.table is None:
            self._place_grid(p.pre_arm.origin)
        episode_resume.listen(self.episodes, p)  # the rUAVs' running episode, if any
        episode_resume.refuse_if_landed_mid_episode(self.episodes, airborne, self.event)
        p.take_off(self.m.deployment.ruav_altitude_m + self.m.radio.separation_m, airborne)
        x, y, _ = p.v.pos
        if self.m.deployment.start_cell is not None and self.episodes.running() is None:
            r, c = self.m.deployment.start_cell
            self.begin_at(grid.cell_index(r, c, self.m.grid.cols))
        else:  # no start cell, or resuming a running episode: the cell the vehicle is over
            self.begin_at(grid.nearest_cell(self.m, x, y))
        p.take_control(self.start_cell)

    def _place_grid(self, origin) -> None:
        """The geographic mission's grid in this autopilot's frame, from its EKF origin."""
        try:
            self.m = grid.localise(self.m, origin, self.pilot.v.flavour)
        except ValueError as e:
            raise UserError(str(e)) from None
        fence = Geofence.for_mission(self.m)
        self.table = DecisionTable(self.m, self.q, fence)
        self.pilot.use_fence(fence)
        self.event("grid_placed", origin_ned_m=[round(x, 3) for x in self.m.deployment.origin_ned_m])

    def begin_at(self, start_cell: int) -> None:
        """The flight starts over ``start_cell``: the pilot streams its setpoint from now on."""
        self.start_cell = self.cell = start_cell
        self.pilot.start_streaming(self.table.setpoints[start_cell])

    def fly_to_start(self) -> None:
        p = self.pilot
        sp = self.table.setpoints[self.start_cell]
        dist = math.dist(p.v.pos, sp)
        budget_v = 30.0 + 3.0 * dist / self.m.deployment.max_speed_m_s
        p.fly_to_start(sp, budget_v + 60.0, f"the charger to reach start cell {self.start_cell}")
        t0_running = self.episodes.running()
        if t0_running is not None:
            self.resume_episode(t0_running)  # same t0, same decision phase, batteries at t0
            return
        # t0 = the next whole vehicle second: the rUAVs report at whole seconds, so with a whole T
        # every decision time t0 + k*T coincides with a report (same batteries as offline).
        self.start_episode(int(math.ceil(p.v.pos_ms / 1000.0) * 1000))

    def start_episode(self, t0_ms: int) -> None:
        """The episode's time origin: the batteries now are the initial ones, decision 0 is due at t0;
        EP_START tells the rUAVs."""
        self.t0_ms = t0_ms
        self.t0_v = t0_ms / 1000.0
        self.k = 0
        self.event("episode_start", t0_ms=self.t0_ms, start_cell=self.start_cell,
                   batteries_wh=[round(r.battery_wh, 3) for r in self.ruavs.ruavs])
        self.ruavs.start_episode()
        self.next_ep_start_v = 0.0
        self._send_ep_start(self.clock.now())

    def resume_episode(self, t0_ms: int) -> None:
        """Adopt the running episode (companion.episode_resume): t0, the decision phase, the
        batteries at t0, who already left."""
        rec = self.episodes
        self.t0_ms, self.t0_v = t0_ms, t0_ms / 1000.0
        now = self.clock.now()
        self.ruavs.adopt_episode(self.t0_v, rec.b0_wh)
        self.k = episode_resume.next_decision(self.t0_v, now, self.m.step_s)
        self.next_ep_start_v = 0.0
        self.event("episode_resumed", t0_ms=t0_ms, next_decision=self.k, start_cell=self.start_cell,
                   batteries_at_t0_wh=[round(rec.b0_wh[s], 3) for s in rec.sysids],
                   already_left=[r.sysid for r in self.ruavs.ruavs if r.gone])
        self._send_ep_start(now)

    def start_mission(self) -> None:
        """Decisions from now on (MISSION): decision ``self.k`` is the next one due, 0 for a new episode
        (start_episode), later for a resumed one (resume_episode)."""
        self.pilot.start_mission()

    def fly_mission(self) -> None:
        self.start_mission()
        gc.freeze()  # O(1): what exists now lives all flight; keep it out of the collector's scans
        while not self.ruavs.all_left(self.clock.now(), END_SILENCE_FACTOR):
            self.spin()
        self.completed = not self.pilot.control.passive
        self.event("mission_over", completed=self.completed)

    def end(self) -> None:
        p = self.pilot
        if p.end() and p.pre_arm is not None:
            check = preflight.after_flight(p, p.pre_arm)
            self.event("fence_after_flight", status=check.status, why=check.why)
        p.done()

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
        sending = self.pilot.takes_decisions
        if sending:
            self.pilot.fly_to(d.setpoint_ned, now)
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
            "bad_frames": self.last_bad_frames,
        })
        self.decisions += 1
        self.k += 1

    # ------------------------------------------------------------------ the summary

    def summary(self) -> dict:
        return summarize(self)


def _num(x):
    return x if isinstance(x, (int, float)) else None
