"""The companion's link and takeover failsafes (issue 4): autopilot HEARTBEAT lost, link back, the
vehicle leaving OFFBOARD/GUIDED (the autopilot's own setpoint-loss fallback, or a pilot), resuming.

A mixin of :class:`companion.runner.Companion`. What it decides it does through the companion's
control state (companion.control_state): LINK_LOST, RESUMING, PASSIVE and back.
"""

from __future__ import annotations

from companion import autopilot as ap
from companion.control_state import BACK_TO_STAGE, Resume, State
from companion.mavlink import mavlink, result_name

STREAM_PAUSE_S = 1.0  # vehicle: a setpoint pause this long lets PX4 leave OFFBOARD (COM_OF_LOSS_T default)
# (D) After our stream resumes (from a pause or a link loss) PX4 may still report a fallback it
# decided before our setpoints reached it again. The watch for it ends once this many HEARTBEATs
# sent after the resume (by the vehicle timestamp received just before them) showed the vehicle
# still in OFFBOARD/GUIDED, and at least the failsafe wall floor (0.1 s) has passed (for the
# uplink's latency, large in vehicle seconds at high speed-ups); in any case after
# FALLBACK_WATCH_MAX_S vehicle seconds (a vehicle that sends no timestamps). Counting HEARTBEATs
# rather than timing a window keeps it at about 2 vehicle s at any speed-up and under stalls.
FALLBACK_WATCH_HEARTBEATS = 2
FALLBACK_WATCH_MAX_S = 5.0


class LinkFailsafeMixin:
    def _mode_changed(self, now: float, wall: float, gap: bool) -> None:
        """The HEARTBEAT shows the vehicle out of OFFBOARD/GUIDED while we were in control: right after
        a link outage or a pause of our stream it is the autopilot's failsafe, otherwise a pilot."""
        v = self.v
        mode = ap.mode_name(v.flavour, v.custom_mode)
        paused_now = self._stream_pause_s(now, wall) is not None
        watching = self._fallback_watch_active(now, wall)
        if gap or ((paused_now or watching) and ap.is_setpoint_loss_fallback(v.flavour, v.custom_mode)):
            # (D) Right after a link outage, or into PX4's fallback mode during or just after a pause
            # of our stream: the autopilot's own setpoint-loss failsafe (COM_OF_LOSS_T), decided
            # meanwhile. (Any other mode, with the link up, was a pilot's or a GCS's choice.)
            why = ("heartbeat gap before it" if gap else "our setpoint stream is paused" if paused_now
                   else "our setpoint stream only just resumed")
            self.event("failsafe_mode_lost", mode=mode, reason=why)
            self._mode_left_during_link_loss(mode)
        else:
            self._pilot_override(f"mode changed to {mode}")

    def _stream_pause_s(self, now: float, wall: float) -> float | None:
        """Vehicle seconds since our last setpoint, if that is long enough for PX4's COM_OF_LOSS_T
        fallback (and longer than the wall floor); else None.

        (D) The vehicle time between is the larger of our clock's difference and the wall time times
        the speed-up: after a stall of this process (and of the vehicle's, which then sends the
        states it skipped in one burst) the queued timestamps hold our clock back. Measured at 100x
        on a loaded machine: 0.2 s of wall time without a setpoint read as 0.7 vehicle s, PX4 (the
        mock) fell back, and its POSCTL was taken for a pilot."""
        if self.last_sp_v is None:
            return None
        wall_gap = wall - self.last_sp_wall
        if self.opts.lockstep:  # vehicle time stood still while we were not scheduled
            return now - self.last_sp_v if now - self.last_sp_v > STREAM_PAUSE_S else None
        gap = max(now - self.last_sp_v, wall_gap * self.clock.speedup)
        return gap if gap > STREAM_PAUSE_S and wall_gap > self.opts.failsafe_wall_floor_s else None

    def _watch_for_fallback(self, now: float, wall: float) -> None:
        """Our setpoints flow again (after a pause or a link loss): start (or restart) the watch."""
        self.fallback_watch = {"from_v": now, "from_wall": wall, "seen": 0}

    def _saw_in_control(self, stamp_v: float) -> None:
        """A HEARTBEAT showed the vehicle in OFFBOARD/GUIDED, sent at about vehicle time ``stamp_v``."""
        w = self.fallback_watch
        if w is not None and stamp_v > w["from_v"]:
            w["seen"] += 1

    def _fallback_watch_active(self, now: float, wall: float) -> bool:
        """Could a mode change now still be a fallback decided before our stream resumed? (A watch
        that is over is dropped.)"""
        w = self.fallback_watch
        if w is None:
            return False
        if wall - w["from_wall"] >= self.opts.failsafe_wall_floor_s and (
                w["seen"] >= FALLBACK_WATCH_HEARTBEATS or now - w["from_v"] > FALLBACK_WATCH_MAX_S):
            self.fallback_watch = None
            return False
        return True

    def _check_link(self, now: float) -> None:
        if self.v.hb_v is None or self.v.hb_lost:
            return
        age = now - self.v.hb_v
        if (age > self.m.failsafe.heartbeat_timeout_s
                and self.wall.now() - self.v.hb_wall > self.opts.failsafe_wall_floor_s):
            self.v.hb_lost = True
            if self.control.state not in (State.PASSIVE, State.DONE):
                self.control.go(State.LINK_LOST, f"no HEARTBEAT for {age:.3f} s")
            self.event("failsafe_heartbeat_lost", heartbeat_age_s=round(age, 3),
                       detail="stopped commanding", speedup_estimate=round(self.clock.speedup, 3))

    def _link_regained(self) -> None:
        v = self.v
        mode = ap.mode_name(v.flavour, v.custom_mode)
        if self.control.state is not State.LINK_LOST:  # PASSIVE: for ever, whatever the link does
            self.event("heartbeat_regained", mode=mode, armed=v.armed)
            return
        if not self.control.flying:
            self.control.go(BACK_TO_STAGE, "HEARTBEAT back (not flying under our command)")
            self.event("heartbeat_regained", mode=mode, armed=v.armed)
            return
        if v.armed and ap.in_mode(v.flavour, v.custom_mode, self.guided):
            self.control.go(BACK_TO_STAGE, f"HEARTBEAT back, still armed in {mode}")
            self.event("failsafe_cleared", mode=mode, detail="still in control; resuming the setpoint stream")
            return
        if not v.armed:
            self._passive("disarmed during the link loss", mode=mode)
            return
        self._mode_left_during_link_loss(mode)

    def _mode_left_during_link_loss(self, mode: str) -> None:
        v = self.v
        if not ap.is_setpoint_loss_fallback(v.flavour, v.custom_mode):
            # Not the autopilot's own reaction to our silence (PX4: Position/Altitude/Hold): a pilot
            # or another failsafe (RTL, LAND, a battery failsafe) chose it. Never switch back.
            self._passive(f"vehicle left {self.guided.name} during the link loss for {mode}, "
                          "not the autopilot's setpoint-loss fallback: someone else has the vehicle", mode=mode)
            return
        if self.m.failsafe.resume_after_link_loss:
            self.control.go(State.RESUMING, f"{mode} is the autopilot's setpoint-loss fallback",
                            resume=Resume(since_v=v.hb_v, since_wall=self.timer()))
            self.event("failsafe_resume_wait", mode=mode, link_stable_s=self.m.failsafe.link_stable_s)
        else:
            self._passive(f"vehicle left {self.guided.name} during the link loss "
                          f"(now {mode}) and failsafe.resume_after_link_loss is false", mode=mode)

    def _passive(self, reason: str, **detail) -> None:
        """Give up for good (``failsafe_passive``): someone else has the vehicle, or re-entering failed."""
        self.control.go(State.PASSIVE, reason, cause="failsafe_passive")
        self.stream_sp = None
        self.event("failsafe_passive", reason=reason, **detail)

    def _resume_tick(self, now: float) -> None:
        r = self.control.resume
        if r.pending is None:
            need = self.m.failsafe.link_stable_s
            if self.v.flavour == ap.PX4:
                need = max(need, self.opts.prestream_s)  # the stream (sent meanwhile) must precede OFFBOARD
            if now - r.since_v >= need and (self.v.flavour != ap.PX4
                                            or self.wall.now() - r.since_wall >= self.opts.prestream_wall_s):
                r.pending = self.start_command(mavlink.MAV_CMD_DO_SET_MODE,
                                               mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                               self.guided.param2, self.guided.param3)
            return
        p = r.pending
        if not p.done:
            return
        if p.timed_out or p.result != mavlink.MAV_RESULT_ACCEPTED:
            self._passive(f"re-entering {self.guided.name} failed: "
                          f"{'no ACK' if p.timed_out else result_name(p.result)}")
            return
        if ap.in_mode(self.v.flavour, self.v.custom_mode, self.guided) and self.v.armed:
            self.control.go(BACK_TO_STAGE, f"{self.guided.name} re-entered")
            self.event("failsafe_cleared", mode=self.guided.name, detail="re-entered after the link loss")
            return
        if r.acked_wall is None:
            r.acked_wall = self.timer()
        elif self.timer() - r.acked_wall > 5.0:
            self._passive(f"{self.guided.name} acknowledged but not reported by HEARTBEAT")

    def _pilot_override(self, why: str) -> None:
        self.control.go(State.PASSIVE, why, cause="pilot_override")
        self.stream_sp = None
        self.event("pilot_override", reason=why, detail="stopped streaming; will not switch the mode back")
