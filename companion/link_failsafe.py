"""The companion's link and takeover failsafes (issue 4): autopilot HEARTBEAT lost, link back, the
vehicle leaving OFFBOARD/GUIDED (the autopilot's own setpoint-loss fallback, or a pilot), resuming.

A mixin of :class:`companion.runner.Companion`, on its state: ``link_lost``, ``controlled``,
``passive`` (never command again), ``resume`` (re-entering the mode after a link loss), ``override``.
"""

from __future__ import annotations

import time

from companion import autopilot as ap
from companion.mavlink import mavlink

STREAM_PAUSE_S = 1.0  # vehicle: a setpoint pause this long lets PX4 leave OFFBOARD (COM_OF_LOSS_T default)
RECENT_LINK_LOSS_WALL_S = 0.3  # (D) a mode change this soon after the link returned belongs to the outage


class LinkFailsafeMixin:
    def _mode_changed(self, now: float, wall: float, gap: bool) -> None:
        """The HEARTBEAT shows the vehicle out of OFFBOARD/GUIDED while we were in control: right after
        a link outage or a pause of our stream it is the autopilot's failsafe, otherwise a pilot."""
        v, f = self.v, self.m.failsafe
        mode = ap.mode_name(v.flavour, v.custom_mode)
        recently_back = self.link_back_v is not None and (
            now - self.link_back_v <= f.link_stable_s or wall - self.link_back_wall <= RECENT_LINK_LOSS_WALL_S)
        paused_now = (self.last_sp_v is not None and now - self.last_sp_v > STREAM_PAUSE_S
                      and wall - self.last_sp_wall > self.opts.failsafe_wall_floor_s)
        paused_recently = self.stream_pause_v is not None and (
            now - self.stream_pause_v <= f.link_stable_s or wall - self.stream_pause_wall <= RECENT_LINK_LOSS_WALL_S)
        if gap or recently_back or paused_now or paused_recently:
            # (D) The mode change arrives right after a link outage: the autopilot's own
            # setpoint-loss failsafe (PX4 COM_OF_LOSS_T), decided while the link was down.
            why = ("heartbeat gap before it" if gap else "link only just back" if recently_back
                   else "our setpoint stream had paused")
            self.event("failsafe_mode_lost", mode=mode, reason=why)
            self._mode_left_during_link_loss(mode)
        else:
            self._pilot_override(f"mode changed to {mode}")

    def _check_link(self, now: float) -> None:
        if self.v.hb_v is None or self.link_lost:
            return
        age = now - self.v.hb_v
        if (age > self.m.failsafe.heartbeat_timeout_s
                and time.perf_counter() - self.v.hb_wall > self.opts.failsafe_wall_floor_s):
            self.link_lost = True
            self.resume = None
            self.event("failsafe_heartbeat_lost", heartbeat_age_s=round(age, 3),
                       detail="stopped commanding", speedup_estimate=round(self.clock.speedup, 3))

    def _link_regained(self) -> None:
        v = self.v
        mode = ap.mode_name(v.flavour, v.custom_mode)
        if self.passive or not self.flying:
            self.event("heartbeat_regained", mode=mode, armed=v.armed)
            return
        if v.armed and ap.in_mode(v.flavour, v.custom_mode, self.guided):
            self.controlled = True
            self.resume = None
            self.event("failsafe_cleared", mode=mode, detail="still in control; resuming the setpoint stream")
            return
        if not v.armed:
            self.controlled = False
            self.passive = True
            self.stream_sp = None
            self.event("failsafe_passive", reason="disarmed during the link loss", mode=mode)
            return
        self._mode_left_during_link_loss(mode)

    def _mode_left_during_link_loss(self, mode: str) -> None:
        v = self.v
        self.controlled = False
        if not ap.is_setpoint_loss_fallback(v.flavour, v.custom_mode):
            # Not the autopilot's own reaction to our silence (PX4: Position/Altitude/Hold): a pilot
            # or another failsafe (RTL, LAND, a battery failsafe) chose it. Never switch back.
            self.passive = True
            self.stream_sp = None
            self.event("failsafe_passive", reason=f"vehicle left {self.guided.name} during the link loss for {mode}, "
                       "not the autopilot's setpoint-loss fallback: someone else has the vehicle", mode=mode)
            return
        if self.m.failsafe.resume_after_link_loss:
            self.resume = {"since_v": v.hb_v, "since_wall": time.monotonic(), "pending": None}
            self.event("failsafe_resume_wait", mode=mode, link_stable_s=self.m.failsafe.link_stable_s)
        else:
            self.passive = True
            self.stream_sp = None
            self.event("failsafe_passive", reason=f"vehicle left {self.guided.name} during the link loss "
                       f"(now {mode}) and failsafe.resume_after_link_loss is false", mode=mode)

    def _resume_tick(self, now: float) -> None:
        r = self.resume
        if self.link_lost or self.passive:
            self.resume = None
            return
        if r["pending"] is None:
            need = self.m.failsafe.link_stable_s
            if self.v.flavour == ap.PX4:
                need = max(need, self.opts.prestream_s)  # the stream (sent meanwhile) must precede OFFBOARD
            if now - r["since_v"] >= need and (self.v.flavour != ap.PX4
                                                or time.monotonic() - r["since_wall"] >= self.opts.prestream_wall_s):
                r["pending"] = self.start_command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                                  self.guided.param2, self.guided.param3)
                r["acked_wall"] = None
            return
        p = r["pending"]
        if not p.done:
            return
        if p.timed_out or p.result != mavlink.MAV_RESULT_ACCEPTED:
            self.passive = True
            self.resume = None
            self.event("failsafe_passive", reason=f"re-entering {self.guided.name} failed: "
                       f"{'no ACK' if p.timed_out else ap.result_name(p.result)}")
            return
        if ap.in_mode(self.v.flavour, self.v.custom_mode, self.guided) and self.v.armed:
            self.controlled = True
            self.resume = None
            self.event("failsafe_cleared", mode=self.guided.name, detail="re-entered after the link loss")
            return
        if r["acked_wall"] is None:
            r["acked_wall"] = time.monotonic()
        elif time.monotonic() - r["acked_wall"] > 5.0:
            self.passive = True
            self.resume = None
            self.event("failsafe_passive", reason=f"{self.guided.name} acknowledged but not reported by HEARTBEAT")

    def _pilot_override(self, why: str) -> None:
        self.controlled = False
        self.flying = False
        self.passive = True
        self.override = True
        self.stream_sp = None
        self.resume = None
        self.event("pilot_override", reason=why, detail="stopped streaming; will not switch the mode back")
