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
# still in OFFBOARD/GUIDED; in any case after FALLBACK_WATCH_MAX_S vehicle seconds. Counting
# HEARTBEATs rather than timing a window keeps it at about 2 vehicle s at any speed-up.
FALLBACK_WATCH_HEARTBEATS = 2
FALLBACK_WATCH_MAX_S = 5.0
MODE_CONFIRM_S = 5.0  # vehicle: an acknowledged mode change not shown by a HEARTBEAT within this failed


class LinkFailsafeMixin:
    def _mode_changed(self, now: float, gap: bool, silent_s: float) -> None:
        """The HEARTBEAT shows the vehicle out of OFFBOARD/GUIDED while we were in control: right after
        a link outage or a pause of our stream it is the autopilot's failsafe, otherwise a pilot."""
        v = self.v
        mode = ap.mode_name(v.flavour, v.custom_mode)
        paused_now = self._stream_pause_s(now, silent_s) is not None
        watching = self._fallback_watch_active(now)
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

    def _stream_pause_s(self, now: float, silent_s: float = 0.0) -> float | None:
        """Vehicle seconds since our last setpoint, if that is long enough for PX4's COM_OF_LOSS_T
        fallback; else None. ``silent_s``: how long the autopilot has been silent (free-running, in
        wall time; companion.runner): the stream, clocked by its timestamps, stood still as long."""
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

    def _check_link(self, now: float) -> None:
        """HEARTBEAT lost: none for failsafe.heartbeat_timeout_s of vehicle time; or, free-running,
        vehicle time itself stood still that long in wall time (no message from the autopilot at
        all: a dead link has no vehicle clock). In lockstep the vehicle's ticks keep vehicle time
        moving through a telemetry blackout, so vehicle time alone decides."""
        if self.v.hb_v is None or self.v.hb_lost:
            return
        timeout = self.m.failsafe.heartbeat_timeout_s
        age = now - self.v.hb_v
        silent_s = self._autopilot_silent_s()
        if age > timeout or silent_s > timeout:
            self.v.hb_lost = True
            why = f"no HEARTBEAT for {age:.3f} s" if age > timeout else f"no message for {silent_s:.3f} s (wall)"
            if self.control.state not in (State.PASSIVE, State.DONE):
                self.control.go(State.LINK_LOST, why)
            self.event("failsafe_heartbeat_lost", heartbeat_age_s=round(age, 3), detail="stopped commanding",
                       **({} if age > timeout else {"silent_wall_s": round(silent_s, 3)}))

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
                            resume=Resume())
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
        if r.since_v is None:
            if self.v.hb_unstamped:
                return  # the link is up from the HEARTBEAT's vehicle time: the next timestamp
            r.since_v = self.v.hb_v
        if r.pending is None:
            need = self.m.failsafe.link_stable_s
            if self.v.flavour == ap.PX4:
                need = max(need, self.opts.prestream_s)  # the stream (sent meanwhile) must precede OFFBOARD
            if now - r.since_v >= need:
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
        if r.acked_v is None:
            r.acked_v = now
        elif now - r.acked_v > MODE_CONFIRM_S:
            self._passive(f"{self.guided.name} acknowledged but not reported by HEARTBEAT")

    def _pilot_override(self, why: str) -> None:
        self.control.go(State.PASSIVE, why, cause="pilot_override")
        self.stream_sp = None
        self.event("pilot_override", reason=why, detail="stopped streaming; will not switch the mode back")
