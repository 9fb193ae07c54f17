"""The companion's flight, stage by stage: connect, prepare (arm, take off, OFFBOARD/GUIDED), fly to
the start cell, the mission's decisions, the end (land or hold).

A mixin of :class:`companion.runner.Companion`: every wait is a loop of its ``spin`` (through
``wait_for`` or ``command``), and every stage change goes through its control state
(``self.control.go``, companion.control_state).
"""

from __future__ import annotations

import gc
import math

from companion import autopilot as ap
from companion import autopilot_params, episode_resume, failsafe_params, landing, speed_limits
from companion.control_state import State
from companion.core import grid
from companion.core.errors import UserError
from companion.mavlink import mavlink
from companion.readiness import wait_until_ready

# (D) The mission ends on silence only after 3 telemetry timeouts of vehicle time; a stale rUAV
# counts as level 0 (docs/model.md) from the first timeout, but a silent fleet may come back.
END_SILENCE_FACTOR = 3.0


class FlightStagesMixin:
    def connect(self) -> None:
        """Heartbeats only, until the autopilot's HEARTBEAT and every rUAV's first report arrive."""
        gc.collect()  # the one full collection (~50 ms), while nothing is streaming yet
        gc.freeze()
        url = self.ap_link.url
        self.say(f"waiting for an autopilot HEARTBEAT on {url} ...")
        w0 = self.wall.now()
        while self.v.sysid is None:
            self.spin()
            if self.wall.now() - w0 > self.opts.connect_timeout_s:
                raise UserError(f"--autopilot {url}: no PX4/ArduPilot HEARTBEAT within "
                                f"{self.opts.connect_timeout_s:g} s (check the URL: udpin:0.0.0.0:14540 for "
                                f"PX4 SITL, tcp:127.0.0.1:5760 for ArduPilot SITL)")
        self.say(f"autopilot: {self.v.flavour} (system {self.v.sysid}), mode "
                 f"{ap.mode_name(self.v.flavour, self.v.custom_mode)}; waiting for the rUAVs' BATTERY_STATUS ...")
        w0 = self.wall.now()
        while not self.ruavs.all_reported():
            self.spin()
            if self.wall.now() - w0 > self.opts.ruav_wait_s:
                missing = [r.sysid for r in self.ruavs.ruavs if r.battery_wh is None]
                where = self.ruav_link.url if self.ruav_link else url
                raise UserError(f"no BATTERY_STATUS from rUAV system(s) {missing} on {where} within "
                                f"{self.opts.ruav_wait_s:g} s (deployment.ruav_system_ids, --ruav-link)")
        self.event("vehicle_checked", flavour=self.v.flavour,
                   batteries_wh=[None if r.battery_wh is None else round(r.battery_wh, 3) for r in self.ruavs.ruavs])

    def prepare(self) -> None:
        """Streams, arm, take off, OFFBOARD/GUIDED; ends with the vehicle under our control."""
        self.control.go(State.PREPARE)
        fl = self.v.flavour
        for msg_id, rate in ((mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, self.opts.position_rate_hz),
                             (mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 2.0),
                             (mavlink.MAVLINK_MSG_ID_SYS_STATUS, 1.0)):
            try:
                self.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / rate,
                             what=f"SET_MESSAGE_INTERVAL {msg_id}")
            except ap.FlightError as e:
                self.event("message_interval_failed", message_id=msg_id, detail=str(e))
        if not self.v.armed:
            wait_until_ready(self, self.opts.ready_timeout_s)  # SYS_STATUS pre-arm, a position
        speed_limits.apply(self)  # the mission's speed/accel limits on the autopilot, read back
        failsafe_params.check(self)  # the autopilot's failsafes against the mission's: reported
        self.wait_for(lambda: self.v.pos is not None, "LOCAL_POSITION_NED from the autopilot", vehicle_s=10.0)
        alt = self.m.deployment.ruav_altitude_m + self.m.radio.separation_m
        airborne = self.v.armed and -self.v.pos[2] > 1.0
        if airborne:
            self.event("already_airborne", altitude_m=round(-self.v.pos[2], 2))
        episode_resume.listen(self)  # the rUAVs' running episode, if any
        episode_resume.refuse_if_landed_mid_episode(self, airborne)
        if fl == ap.ARDUPILOT and not ap.in_mode(fl, self.v.custom_mode, self.guided):
            self.set_mode(self.guided)  # ArduCopter takes off in GUIDED
        if fl == ap.PX4 and not airborne:
            self._set_param("MIS_TAKEOFF_ALT", alt)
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
        x, y, _ = self.v.pos
        if self.m.deployment.start_cell is not None and self.episodes.running() is None:
            r, c = self.m.deployment.start_cell
            self.start_streaming(grid.cell_index(r, c, self.m.grid.cols))
        else:  # no start cell, or resuming a running episode: the cell the vehicle is over
            self.start_streaming(grid.nearest_cell(self.m, x, y))
        if fl == ap.PX4:
            v0 = self.clock.now()
            self.wait_for(lambda: self.clock.now() - v0 >= self.opts.prestream_s, "setpoint pre-stream")
        if not ap.in_mode(fl, self.v.custom_mode, self.guided):
            self.set_mode(self.guided)
        self.enter_control()

    def start_streaming(self, start_cell: int) -> None:
        """Stream the start cell's setpoint from now on (PX4 wants the stream before OFFBOARD)."""
        self.start_cell = self.cell = start_cell
        self.stream_sp = self.table.setpoints[start_cell]
        self.next_sp_v = self.clock.now()

    def enter_control(self) -> None:
        """OFFBOARD/GUIDED is confirmed: the vehicle is ours (TO_START)."""
        self.control.go(State.TO_START)
        self.event("in_control", mode=self.guided.name, start_cell=self.start_cell)

    def _check_not_taken_over(self) -> None:
        """After our takeoff the vehicle is in GUIDED (ArduCopter) or AUTO.TAKEOFF/LOITER (PX4); any
        other mode or a disarm means someone else took over: never switch back, give up."""
        fl, mode = self.v.flavour, self.v.custom_mode
        ok = (ap.in_mode(fl, mode, self.guided) if fl == ap.ARDUPILOT
              else ap.in_mode(fl, mode, ap.px4_mode("AUTO", "LOITER"))
              or ap.in_mode(fl, mode, ap.px4_mode("AUTO", "TAKEOFF")) or ap.in_mode(fl, mode, self.guided))
        if not ok or not self.v.armed:
            name = ap.mode_name(fl, mode) if self.v.armed else "disarmed"
            self.control.go(State.PASSIVE, f"{name} during the takeoff", cause="pilot_override")
            self.stream_sp = None
            self.event("pilot_override", reason=f"{name} during the takeoff", detail="not taking the vehicle back")
            raise ap.FlightError(f"the vehicle was taken over during the takeoff ({name}); not switching back")

    def _set_param(self, name: str, value: float) -> None:
        """PARAM_SET, resent until PARAM_VALUE confirms it; unconfirmed is logged, not fatal."""
        p = self.start_param_set(name, value)
        while not p.done:
            self.spin()
        if p.timed_out:
            self.event("param_set_unconfirmed", param=name)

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

    def fly_to_start(self) -> None:
        sp = self.table.setpoints[self.start_cell]
        tol = self.opts.arrive_tol_m

        def arrived() -> bool:
            x, y, z = self.v.pos
            return math.hypot(x - sp[0], y - sp[1]) <= tol and abs(z - sp[2]) <= tol
        x, y, z = self.v.pos
        dist = math.dist((x, y, z), sp)
        budget_v = 30.0 + 3.0 * dist / self.m.deployment.max_speed_m_s
        self.wait_for(lambda: self.control.passive or arrived(), f"the charger to reach start cell {self.start_cell}",
                      vehicle_s=budget_v + 60.0)
        if self.control.passive:
            raise ap.FlightError("pilot took over before the start cell was reached")
        t0_running = self.episodes.running()
        if t0_running is not None:
            episode_resume.resume(self, t0_running)  # same t0, same decision phase, batteries at t0
            return
        # t0 = the next whole vehicle second: the rUAVs report at whole seconds, so with a whole T
        # every decision time t0 + k*T coincides with a report (same batteries as offline).
        self.start_episode(int(math.ceil(self.v.pos_ms / 1000.0) * 1000))

    def start_episode(self, t0_ms: int) -> None:
        """The episode's time origin: the batteries now are the initial ones, decision 0 is due at t0;
        EP_START tells the rUAVs."""
        self.t0_ms = t0_ms
        self.t0_v = t0_ms / 1000.0
        self.k = 0
        self.event("episode_start", t0_ms=self.t0_ms, start_cell=self.start_cell,
                   batteries_wh=[round(r.battery_wh, 3) for r in self.ruavs.ruavs])
        for r in self.ruavs.ruavs:
            r.initial_wh = r.battery_wh
        self.next_ep_start_v = 0.0
        self._send_ep_start(self.clock.now())

    def start_mission(self) -> None:
        """Decisions from now on (MISSION): decision ``self.k`` is the next one due, 0 for a new episode
        (start_episode), later for a resumed one (episode_resume.resume)."""
        self.control.go(State.MISSION)

    def fly_mission(self) -> None:
        self.start_mission()
        gc.freeze()  # O(1): what exists now lives all flight; keep it out of the collector's scans
        while not self.ruavs.all_left(self.clock.now(), END_SILENCE_FACTOR):
            self.spin()
        self.completed = not self.control.passive
        self.event("mission_over", completed=self.completed)

    def end(self) -> None:
        in_control = self.control.in_control and self.may_command()
        self.control.go(State.ENDING)  # our own mode change below is no pilot override
        self.stream_sp = None
        if not in_control:
            self.event("end_without_control", detail="not commanding the vehicle (passive, link lost or resuming)")
            return
        fl = self.v.flavour
        if self.m.deployment.on_end == "hold":
            if fl == ap.PX4:
                self.set_mode(ap.hold_mode(fl))
            self.event("holding",
                       detail="ArduCopter GUIDED holds the last setpoint" if fl == ap.ARDUPILOT else "AUTO.LOITER")
            return
        if fl == ap.PX4:
            self.command(mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, float("nan"), float("nan"), float("nan"), float("nan"),
                         what="land")
        else:
            self.set_mode(ap.land_mode(fl))
        limit_v = self._land_limit_vehicle_s()  # companion/landing
        self.event("landing", limit_vehicle_s=round(limit_v, 1))
        try:
            self.wait_for(lambda: not self.v.armed or self.v.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND,
                          "the vehicle to land", vehicle_s=limit_v)
            self.event("landed")
        except ap.FlightError:
            self.event("landing_unconfirmed", detail=f"not on the ground after {limit_v:.0f} vehicle s")

    def _land_limit_vehicle_s(self) -> float:
        name = landing.DESCENT_PARAM[self.v.flavour][0]
        speed = landing.descent_speed_m_s(self.v.flavour, autopilot_params.read(self, [name]))
        altitude = -self.v.pos[2] if self.v.pos is not None else 0.0
        return landing.land_limit_vehicle_s(altitude, speed)

    def run(self) -> None:
        self.connect()
        self.prepare()
        self.fly_to_start()
        self.fly_mission()
        self.end()
        self.control.go(State.DONE)
