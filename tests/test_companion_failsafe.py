"""Companion failsafes, driven in-process with fake links and a hand-driven wall clock (deterministic,
no real sleep): pilot takeover, heartbeat loss and return, resume after link loss (on/off), second
autopilot, unknown systems, command retries, refused mode change, geofence clamp, stale rUAV
telemetry. Only the companion's public interface: its message handlers, tick, stream, and its
control state (companion.control_state)."""

from __future__ import annotations

import numpy as np
import pytest

from companion import autopilot as ap
from companion import lockstep
from companion.clock import ManualClock
from companion.control_state import State
from companion.controller import Controller, Options
from companion.core.mission import load_mission
from companion.core.policy_file import Policy
from companion.flight_log import FlightLog
from companion.link import LinkCounters
from companion.mavlink import mavlink
from companion.ruav_telemetry import battery_status_fields

MISSION = "mission_configs/scenario-1.yaml"
SPEEDUP = 1.0  # free-running at a real vehicle's pace: a wall second is a vehicle second


class FakeLink:
    def __init__(self, name="autopilot"):
        self.name, self.url = name, f"fake:{name}"
        self.inbox: list = []
        self.sent: list = []
        self.counters = LinkCounters()
        self.tlog = None

    def poll(self, max_messages=200):
        out, self.inbox = self.inbox, []
        return out

    def send(self, msg):
        self.sent.append(msg)
        return True

    def fileno(self):
        return None

    def cork(self):
        pass  # sends are recorded one by one either way

    def flush(self, uncork=False):
        pass

    def signing(self):
        return {"rejected": 0}

    def close(self):
        pass

    def types(self):
        return [m.get_type() for m in self.sent]

    def clear(self):
        self.sent.clear()


def wire(msg, sysid=1, compid=1):
    """A message as it comes off the wire (with its header)."""
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    return mavlink.MAVLink(None).decode(bytearray(msg.pack(mav)))


def heartbeat(mode: ap.ModeSpec, armed=True, sysid=1, autopilot=mavlink.MAV_AUTOPILOT_PX4, failsafe=False):
    """``failsafe``: PX4 is in a failsafe it took (system_status CRITICAL, companion.failsafe_table)."""
    base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
    status = mavlink.MAV_STATE_CRITICAL if failsafe else mavlink.MAV_STATE_ACTIVE
    return wire(mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, autopilot, base, mode.custom_mode,
                                                  status, 3), sysid)


def position(t_ms, x=5.0, y=5.0, z=-11.0):
    return wire(mavlink.MAVLink_local_position_ned_message(t_ms, x, y, z, 0, 0, 0))


def battery(sysid, wh, gone=False):
    return wire(mavlink.MAVLink_battery_status_message(**battery_status_fields(wh, 100.0, 50.0, gone)), sysid)


def queued(t0_ms, modes, autopilot=mavlink.MAV_AUTOPILOT_PX4, failsafe=False):
    """What queues up while this process is not scheduled: a position and a HEARTBEAT (in each of
    ``modes``) per vehicle second after ``t0_ms``; ``failsafe``: PX4 reports its failsafe in every
    HEARTBEAT out of OFFBOARD."""
    offboard = ap.guided_mode(ap.PX4)
    return [m for i, mode in enumerate(modes, 1)
            for m in (position(t0_ms + 1000 * i),
                      heartbeat(mode, autopilot=autopilot, failsafe=failsafe and mode != offboard))]


class Rig:
    """A Companion in the MISSION phase, in OFFBOARD, with a scripted vehicle clock: free-running
    (vehicle time from the timestamps only), or in lockstep (``lockstep=True``: each 50 ms step of
    the vehicle ends with its TIMESYNC tick, which passes even in a telemetry blackout)."""

    def __init__(self, tmp_path, flavour=ap.PX4, lockstep=False, ap_link=None, **failsafe):
        m = load_mission(MISSION)
        if failsafe:
            m = m.replace("failsafe", **failsafe)
        self.m = m
        q = np.zeros((m.n_states, 9))
        self.ap, self.ru = ap_link or FakeLink(), FakeLink("ruav")
        self.log = FlightLog(tmp_path / "log")
        self.clock = ManualClock(1000.0)
        self.c = Controller(m, Policy(q, {}, "fake.npz"), self.ap, self.ru, self.log,
                            Options(lockstep=lockstep), wall=self.clock)
        self.lockstep = lockstep
        self.t_ms = 10_000
        self.mode = ap.guided_mode(flavour)
        self.autopilot = mavlink.MAV_AUTOPILOT_PX4 if flavour == ap.PX4 else mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
        self.feed(heartbeat(self.mode, autopilot=self.autopilot), position(self.t_ms),
                  heartbeat(self.mode, autopilot=self.autopilot))  # lock, clock, hb time
        for s in m.deployment.ruav_system_ids:
            self.feed_ruav(battery(s, 80.0))
        c = self.c  # prepared, in control over cell 4, the episode starting now
        c.pilot.control.go(State.PREPARE)
        c.begin_at(4)
        c.pilot.confirm_control(4)
        c.start_episode(self.t_ms)
        c.start_mission()
        assert c.pilot.control.state is State.MISSION

    @property
    def wall(self) -> float:
        return self.clock.now()

    @wall.setter
    def wall(self, t: float) -> None:
        self.clock.advance(t - self.clock.now())

    @property
    def state(self) -> State:
        return self.c.pilot.control.state

    def feed(self, *msgs):
        for msg in msgs:
            self.c.on_autopilot_message(msg, self.wall)
        self.c.tick(self.wall)

    def feed_ruav(self, *msgs):
        for msg in msgs:
            self.c.on_ruav_message(msg, self.wall)
        self.c.tick(self.wall)

    def advance(self, vehicle_s, step_s=0.05, hb=True, pos=True, mode=None, armed=True, ruavs=True, failsafe=False):
        """Let vehicle time pass; the vehicle sends 20 Hz positions and 1 Hz heartbeats (``failsafe``:
        reporting PX4's failsafe), the rUAVs 1 Hz batteries (80 Wh), unless told not to."""
        n = round(vehicle_s / step_s)
        for _ in range(n):
            self.wall += step_s / SPEEDUP
            self.t_ms += int(step_s * 1000)
            msgs = [position(self.t_ms)] if pos else []
            if hb and self.t_ms % 1000 == 0:
                msgs.append(heartbeat(mode or self.mode, armed, autopilot=self.autopilot, failsafe=failsafe))
            if self.lockstep:
                msgs.append(wire(lockstep.request(lockstep.tick_ns(self.t_ms / 1000.0))))
            self.feed(*msgs)
            if ruavs and self.t_ms % 1000 == 0:
                self.feed_ruav(*[battery(s, 80.0) for s in self.m.deployment.ruav_system_ids])

    def events(self):
        return [e["event"] for e in self.log.events]


def setpoints(link):
    return [m for m in link.sent if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]


def test_streams_position_setpoints_at_the_rate(tmp_path):
    r = Rig(tmp_path)
    r.ap.clear()
    r.advance(2.0)
    sps = setpoints(r.ap)
    # 15 Hz of vehicle time over 2 s: 30; each 50 ms position tick sends at most one (the 66.7 ms
    # period is longer), so the stream never bunches up
    assert len(sps) == 30
    sp = sps[-1]
    assert sp.coordinate_frame == mavlink.MAV_FRAME_LOCAL_NED and sp.type_mask == 3576
    assert (sp.x, sp.y, sp.z) == pytest.approx(r.c.table.setpoints[4])


def test_pilot_override_stops_streaming_and_never_switches_back(tmp_path):
    r = Rig(tmp_path)
    r.advance(1.0)
    r.ap.clear()
    posctl = ap.px4_mode("POSCTL")
    r.feed(heartbeat(posctl))
    r.advance(10.0, mode=posctl)
    assert "pilot_override" in r.events()
    assert r.state is State.PASSIVE and r.c.pilot.control.taken_over
    assert setpoints(r.ap) == []
    assert "COMMAND_LONG" not in r.ap.types()  # no attempt to take the mode back
    r.advance(5.0, mode=r.mode)  # even if the vehicle comes back to OFFBOARD by itself
    assert setpoints(r.ap) == []


def test_disarm_is_a_takeover(tmp_path):
    r = Rig(tmp_path)
    r.ap.clear()
    r.feed(heartbeat(r.mode, armed=False))
    r.advance(2.0, armed=False)
    assert r.state is State.PASSIVE and setpoints(r.ap) == [] and "pilot_override" in r.events()


@pytest.mark.parametrize("in_lockstep", [False, True], ids=["free-running", "lockstep"])
def test_heartbeat_loss_stops_commanding_then_goes_on_if_still_offboard(tmp_path, in_lockstep):
    """A blackout (no message at all). Free-running vehicle time stands still, so the loss is the
    autopilot's silence in wall time (1x here: the same seconds); in lockstep the ticks go on and
    the HEARTBEAT's age in vehicle time decides."""
    r = Rig(tmp_path, lockstep=in_lockstep)
    r.advance(1.0)
    r.ap.clear()
    r.advance(1.4, hb=False, pos=False)  # blackout, shorter than the timeout: nothing happens
    assert r.state is State.MISSION
    r.advance(0.6, hb=False, pos=False)  # now 2 s without a heartbeat
    assert r.state is State.LINK_LOST and "failsafe_heartbeat_lost" in r.events()
    ev = next(e for e in r.log.events if e["event"] == "failsafe_heartbeat_lost")
    waited = ev["heartbeat_age_s"] if in_lockstep else ev["silent_wall_s"]
    assert 1.5 <= waited < 1.6  # fired within the timeout's resolution (one 50 ms step)
    assert ("silent_wall_s" in ev) is not in_lockstep
    r.ap.clear()
    r.advance(1.0, hb=False, pos=False)
    assert setpoints(r.ap) == []  # stopped commanding
    r.feed(heartbeat(r.mode), position(r.t_ms))
    assert r.state is State.MISSION and "failsafe_cleared" in r.events()
    r.advance(1.0)
    assert len(setpoints(r.ap)) >= 10


def test_resume_after_link_loss_reenters_offboard_after_link_stable(tmp_path):
    r = Rig(tmp_path)
    posctl = ap.px4_mode("POSCTL")
    r.advance(3.0, hb=False, pos=False)
    assert r.state is State.LINK_LOST
    r.ap.clear()
    r.feed(heartbeat(posctl, failsafe=True), position(r.t_ms))  # PX4 fell back during the loss
    assert "failsafe_resume_wait" in r.events() and r.state is State.RESUMING
    r.advance(1.9, mode=posctl, failsafe=True)
    assert "COMMAND_LONG" not in r.ap.types()  # waits for link_stable_s = 2 s
    assert len(setpoints(r.ap)) > 10  # pre-streams meanwhile (PX4 needs > 1 s before OFFBOARD)
    r.advance(0.2, mode=posctl, failsafe=True)
    cmds = [m for m in r.ap.sent if m.get_type() == "COMMAND_LONG"]
    assert len(cmds) == 1 and cmds[0].command == mavlink.MAV_CMD_DO_SET_MODE and cmds[0].param2 == 6
    r.feed(wire(mavlink.MAVLink_command_ack_message(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_RESULT_ACCEPTED)))
    r.feed(heartbeat(r.mode))
    assert r.state is State.MISSION
    assert r.events().count("failsafe_cleared") == 1


def test_mode_left_right_after_a_silent_gap_is_the_autopilots_failsafe_not_a_pilot(tmp_path):
    """The companion did not tick during the outage (e.g. descheduled): the first HEARTBEAT after a
    gap longer than the timeout already shows POSCTL. That is PX4's own setpoint-loss fallback."""
    r = Rig(tmp_path)
    posctl = ap.px4_mode("POSCTL")
    r.advance(1.0)
    # 3 s of vehicle time pass in one jump, nothing ticked in between
    r.wall += 3.0 / SPEEDUP
    r.t_ms += 3000
    r.feed(position(r.t_ms), heartbeat(posctl, failsafe=True))
    assert "pilot_override" not in r.events() and r.state is State.RESUMING
    assert "failsafe_mode_lost" in r.events() and r.state is State.RESUMING
    r.advance(2.5, mode=posctl, failsafe=True)
    cmds = [m for m in r.ap.sent if m.get_type() == "COMMAND_LONG"]
    assert cmds and cmds[-1].command == mavlink.MAV_CMD_DO_SET_MODE


def test_mode_left_after_our_own_stall_is_the_autopilots_failsafe(tmp_path):
    """This process was not scheduled for 3 vehicle s: the queued messages come in one burst, the
    heartbeats 1 s apart, the last one in POSCTL (PX4 left OFFBOARD: our stream had stopped)."""
    r = Rig(tmp_path)
    posctl = ap.px4_mode("POSCTL")
    r.advance(1.0)
    burst = queued(r.t_ms, (r.mode, r.mode, posctl), failsafe=True)
    r.t_ms += 3000
    r.wall += 3.0 / SPEEDUP
    r.feed(*burst)
    assert "pilot_override" not in r.events() and "failsafe_mode_lost" in r.events()
    assert r.state is State.RESUMING


def _stall_then_backlog(r, modes, failsafe=False):
    """This process is not scheduled for len(modes) vehicle s; then it reads the backlog (a position
    and a HEARTBEAT per vehicle second, in each of ``modes``) and its stream resumes."""
    t0 = r.t_ms
    r.wall += len(modes) / SPEEDUP
    r.t_ms = t0 + 1000 * len(modes)
    r.feed(*queued(t0, modes, r.autopilot, failsafe))  # Controller.spin: the input, then the periodic work


def test_fallback_in_the_backlog_read_after_a_stall_is_the_autopilots(tmp_path):
    """The queued HEARTBEATs were sent during the stall: the POSCTL one among them is PX4's fallback,
    even though two OFFBOARD ones came before it (our clock, moved by the queued timestamps, shows
    the pause of our stream)."""
    r = Rig(tmp_path)
    posctl = ap.px4_mode("POSCTL")
    r.advance(1.0)
    _stall_then_backlog(r, (r.mode, r.mode, posctl), failsafe=True)
    assert "pilot_override" not in r.events() and "failsafe_mode_lost" in r.events()
    ev = next(e for e in r.log.events if e["event"] == "failsafe_mode_lost")
    assert ev["reason"] == "our setpoint stream is paused"
    assert r.state is State.RESUMING


def test_pilot_two_heartbeats_after_our_stream_resumed_is_a_pilot(tmp_path):
    """CI saw this at 20x: a stall, then a pilot's switch to Position 4 vehicle s later. Once two
    HEARTBEATs sent after the resume showed OFFBOARD, no fallback can still be coming."""
    r = Rig(tmp_path)
    posctl = ap.px4_mode("POSCTL")
    r.advance(1.0)
    _stall_then_backlog(r, (r.mode,) * 3)
    assert "setpoint_stream_paused" in r.events()
    r.advance(3.0)  # OFFBOARD heartbeats, sent after the resume
    r.ap.clear()
    r.feed(heartbeat(posctl))
    assert "pilot_override" in r.events() and "failsafe_mode_lost" not in r.events()
    assert r.state is State.PASSIVE
    r.advance(5.0, mode=posctl)
    assert setpoints(r.ap) == [] and "COMMAND_LONG" not in r.ap.types()


def test_fallback_after_a_short_blackout_is_the_autopilots(tmp_path):
    """Free-running, a blackout shorter than the heartbeat timeout: vehicle time stood still (no
    timestamp), and so did our stream; the first HEARTBEAT after it, before any timestamp, shows
    POSCTL. The autopilot's silence (wall time, the vehicle's at 1x) is the pause of our stream, so
    this is PX4's fallback; the resume counts the link as up from the next timestamp."""
    r = Rig(tmp_path)
    posctl = ap.px4_mode("POSCTL")
    r.advance(1.0)
    r.advance(1.2, hb=False, pos=False)
    assert r.state is State.MISSION  # under the timeout: no loss
    r.feed(heartbeat(posctl, failsafe=True), position(r.t_ms))
    assert "pilot_override" not in r.events() and "failsafe_mode_lost" in r.events()
    assert r.state is State.RESUMING
    r.ap.clear()
    r.advance(1.9, mode=posctl, failsafe=True)
    assert "COMMAND_LONG" not in r.ap.types()  # link_stable_s (2 s) from the position after the HEARTBEAT
    r.advance(0.2, mode=posctl, failsafe=True)
    assert [m.command for m in r.ap.sent if m.get_type() == "COMMAND_LONG"] == [mavlink.MAV_CMD_DO_SET_MODE]


def test_pilot_after_a_short_silence_in_lockstep_is_a_pilot(tmp_path):
    """In lockstep the ticks keep vehicle time exact through a telemetry blackout shorter than the
    pause a fallback needs: our stream went on, so POSCTL right after it is a pilot's."""
    r = Rig(tmp_path, lockstep=True)
    posctl = ap.px4_mode("POSCTL")
    r.advance(1.0)
    r.advance(0.8, hb=False, pos=False)
    r.feed(heartbeat(posctl), position(r.t_ms))
    assert "pilot_override" in r.events() and r.state is State.PASSIVE


@pytest.mark.parametrize("flavour, mode", [(ap.PX4, ap.px4_mode("AUTO", "RTL")),
                                           (ap.ARDUPILOT, ap.copter_mode("LOITER"))],
                         ids=["px4-rtl", "ardupilot-loiter"])
def test_other_mode_right_after_our_stream_resumed_is_a_takeover(tmp_path, flavour, mode):
    """Only PX4's fallback modes can be its setpoint-loss failsafe; RTL on PX4, or any mode on
    ArduPilot (GUIDED has no such fallback), with the link up is a pilot's or GCS's takeover."""
    r = Rig(tmp_path, flavour=flavour)
    r.advance(1.0)
    _stall_then_backlog(r, (r.mode,) * 2)
    assert "setpoint_stream_paused" in r.events()
    r.t_ms += 50
    r.feed(position(r.t_ms), heartbeat(mode, autopilot=r.autopilot))  # just after
    assert "pilot_override" in r.events() and "failsafe_mode_lost" not in r.events()
    assert r.state is State.PASSIVE and r.c.pilot.control.taken_over


def test_fallback_right_after_the_link_returned_is_the_autopilots(tmp_path):
    """The first HEARTBEAT after the outage still showed OFFBOARD (sent just before PX4 gave up on
    our setpoints); the next one shows POSCTL: the fallback, resumed after link_stable_s."""
    r = Rig(tmp_path)
    posctl = ap.px4_mode("POSCTL")
    r.advance(3.0, hb=False, pos=False)
    assert r.state is State.LINK_LOST
    r.feed(position(r.t_ms), heartbeat(r.mode))
    assert r.state is State.MISSION
    r.advance(1.0, mode=posctl, failsafe=True)
    assert "failsafe_mode_lost" in r.events() and "pilot_override" not in r.events()
    assert r.state is State.RESUMING


def test_link_lost_again_while_resuming(tmp_path):
    r = Rig(tmp_path)
    posctl = ap.px4_mode("POSCTL")
    r.advance(3.0, hb=False, pos=False)
    r.feed(heartbeat(posctl, failsafe=True), position(r.t_ms))
    assert r.state is State.RESUMING
    r.advance(1.0, mode=posctl, failsafe=True)
    r.advance(3.0, hb=False, pos=False)  # lost again before re-entering
    assert r.state is State.LINK_LOST
    r.ap.clear()
    r.feed(heartbeat(posctl, failsafe=True), position(r.t_ms))
    assert r.state is State.RESUMING  # waits for a stable link again
    r.advance(2.2, mode=posctl, failsafe=True)
    assert any(m.get_type() == "COMMAND_LONG" and m.command == mavlink.MAV_CMD_DO_SET_MODE for m in r.ap.sent)


@pytest.mark.parametrize("mode", [ap.px4_mode("AUTO", "RTL"), ap.px4_mode("AUTO", "LAND"), ap.px4_mode("MANUAL"),
                                  ap.px4_mode("STABILIZED")], ids=lambda m: m.name)
def test_no_resume_from_a_mode_that_is_not_the_setpoint_loss_fallback(tmp_path, mode):
    """During the link loss the vehicle went to RTL/LAND (a failsafe) or a manual mode (a pilot):
    someone else has it, even with resume_after_link_loss on; the companion never switches back."""
    r = Rig(tmp_path)
    r.advance(3.0, hb=False, pos=False)
    assert r.state is State.LINK_LOST
    r.ap.clear()
    r.feed(heartbeat(mode), position(r.t_ms))
    r.advance(5.0, mode=mode)
    assert r.state is State.PASSIVE and "failsafe_passive" in r.events()
    assert set(r.ap.types()) <= {"HEARTBEAT"}  # no setpoint, no DO_SET_MODE


def test_ardupilot_mode_change_during_the_link_loss_is_never_undone(tmp_path):
    """ArduCopter's GUIDED does not fall back when setpoints stop, so LOITER after a link loss is a
    pilot's (or a GCS's) choice."""
    r = Rig(tmp_path, flavour=ap.ARDUPILOT)
    loiter = ap.copter_mode("LOITER")
    r.advance(3.0, hb=False, pos=False)
    assert r.state is State.LINK_LOST
    r.ap.clear()
    r.feed(heartbeat(loiter, autopilot=mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA), position(r.t_ms))
    r.advance(5.0, mode=loiter)
    assert r.state is State.PASSIVE and "failsafe_passive" in r.events() and "failsafe_resume_wait" not in r.events()
    assert set(r.ap.types()) <= {"HEARTBEAT"}


def test_ardupilot_still_guided_after_the_link_loss_goes_on(tmp_path):
    r = Rig(tmp_path, flavour=ap.ARDUPILOT)
    r.advance(3.0, hb=False, pos=False)
    assert r.state is State.LINK_LOST
    r.ap.clear()
    r.feed(heartbeat(r.mode, autopilot=r.autopilot), position(r.t_ms))  # still GUIDED, armed
    assert r.state is State.MISSION and "failsafe_cleared" in r.events()
    r.advance(1.0)
    assert len(setpoints(r.ap)) >= 10


def test_no_resume_when_not_configured(tmp_path):
    r = Rig(tmp_path, resume_after_link_loss=False)
    posctl = ap.px4_mode("POSCTL")
    r.advance(3.0, hb=False, pos=False)
    r.ap.clear()
    r.feed(heartbeat(posctl, failsafe=True), position(r.t_ms))
    r.advance(5.0, mode=posctl, failsafe=True)
    assert r.state is State.PASSIVE and "failsafe_passive" in r.events()
    assert r.ap.sent == [] or set(r.ap.types()) <= {"HEARTBEAT"}


def test_second_autopilot_and_unknown_systems_are_ignored(tmp_path):
    r = Rig(tmp_path)
    r.feed(heartbeat(ap.px4_mode("POSCTL"), sysid=7), heartbeat(ap.px4_mode("POSCTL"), armed=False, sysid=7))
    assert r.state is State.MISSION
    assert r.events().count("second_autopilot_ignored") == 1 and r.c.ignored["second_autopilot"] == 2
    before = [x.battery_wh for x in r.c.ruavs.ruavs]
    r.feed_ruav(battery(99, 30.0), battery(99, 10.0, gone=True))
    assert [x.battery_wh for x in r.c.ruavs.ruavs] == before and r.c.ignored["unknown_system"] == 2
    # impossible battery values from a known rUAV: ignored, counted, logged
    bad = battery(11, 50.0)
    bad.energy_consumed = -7
    r.feed_ruav(bad)
    assert r.c.ignored["invalid_battery"] == 1 and r.c.ruavs.ruavs[0].battery_wh == pytest.approx(80.0, abs=0.03)


def test_stale_ruav_counts_as_level_zero(tmp_path):
    r = Rig(tmp_path)
    # rUAV 12 keeps reporting, 11 and 13 fall silent for > 5 s
    for _ in range(7):
        r.advance(1.0, ruavs=False)
        r.feed_ruav(battery(12, 79.0))
    assert "ruav_telemetry_stale" in r.events()
    levels = [r.c.table.level(x.battery_wh, r.c.ruavs.live(x)) for x in r.c.ruavs.ruavs]
    assert levels == [0, 3, 0]


def test_geofence_clamp_is_logged_and_never_sent_outside(tmp_path):
    r = Rig(tmp_path)
    r.ap.clear()
    r.c.pilot.send_setpoint((500.0, -3.0, -200.0), r.c.clock.now())
    sp = setpoints(r.ap)[-1]
    assert r.c.pilot.fence.contains(sp.x, sp.y, sp.z)
    assert "geofence_clamp" in r.events()


def test_command_without_ack_is_retried_then_fails_clearly(tmp_path):
    r = Rig(tmp_path, command_timeout_s=0.02, command_retries=2)
    r.ap.clear()
    with pytest.raises(ap.CommandTimeout, match=r"no COMMAND_ACK.*3 attempts"):
        r.c.pilot.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, what="arm")
    cmds = [m for m in r.ap.sent if m.get_type() == "COMMAND_LONG"]
    assert [m.confirmation for m in cmds] == [0, 1, 2]


def test_command_pending_through_a_short_link_loss_is_resent_once_the_link_is_back(tmp_path):
    """No resend while the link is lost (LINK_LOST: no command), but a link back within the
    command's window (attempts x timeout, 4 s here) lets the resends go on."""
    r = Rig(tmp_path)
    r.ap.clear()
    p = r.c.pilot.start_command(mavlink.MAV_CMD_NAV_TAKEOFF, 0)
    r.advance(2.5, hb=False, pos=False)  # lost after 1.5 s of silence; a resend was due at 2 s
    assert r.state is State.LINK_LOST and not p.done
    sent = [m for m in r.ap.sent if m.get_type() == "COMMAND_LONG"]
    r.feed(heartbeat(r.mode), position(r.t_ms))
    r.advance(0.1)
    assert r.state is State.MISSION and not p.done
    assert len([m for m in r.ap.sent if m.get_type() == "COMMAND_LONG"]) == len(sent) + 1  # resent
    r.advance(5.0)
    assert p.done and p.timed_out  # never answered: it still times out, bounded


def test_command_whose_acks_are_all_lost_but_whose_effect_shows_is_taken(tmp_path):
    """A lossy link can lose every ACK and resend while the command got through: the telemetry
    showing its effect (here: armed) makes it a success, reported, not a flight failure."""
    r = Rig(tmp_path, command_timeout_s=0.02, command_retries=2)
    assert r.c.pilot.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, what="arm",
                       done=lambda: r.c.pilot.v.armed) == mavlink.MAV_RESULT_ACCEPTED
    ev = next(e for e in r.log.events if e["event"] == "command_ack_lost")
    assert ev["attempts"] == 3 and ev["command"] == "MAV_CMD_COMPONENT_ARM_DISARM"
    with pytest.raises(ap.CommandTimeout):  # no effect seen: the failure stands
        r.c.pilot.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, what="arm", done=lambda: False)


class TakeoffOnALossyLink(FakeLink):
    """ArduCopter behind a lossy link: the first NAV_TAKEOFF is taken but its ACK is lost; every
    resend is answered FAILED (ArduCopter refuses a takeoff once it is off the ground). The vehicle
    sends a position every 10 ms of wall time (1x) and climbs 1 m/s from 0.3 s after the first one
    (``climbs=False``: never: the refusal was real)."""

    def __init__(self, t_ms, climbs=True):
        super().__init__()
        self.t_ms, self.climbs, self.climb_from_ms = t_ms, climbs, None

    def send(self, msg):
        super().send(msg)
        if msg.get_type() == "COMMAND_LONG" and msg.command == mavlink.MAV_CMD_NAV_TAKEOFF:
            if msg.confirmation == 0:
                self.climb_from_ms = self.t_ms + 300
            else:
                self.inbox.append(wire(mavlink.MAVLink_command_ack_message(mavlink.MAV_CMD_NAV_TAKEOFF,
                                                                           mavlink.MAV_RESULT_FAILED)))
        return True

    def poll(self, max_messages=200):
        self.t_ms += 10
        up = 0.0
        if self.climbs and self.climb_from_ms is not None and self.t_ms > self.climb_from_ms:
            up = (self.t_ms - self.climb_from_ms) / 1000.0
        self.inbox.append(position(self.t_ms, z=-11.0 - up))
        return super().poll(max_messages)


@pytest.mark.parametrize("climbs", [True, False])
def test_refused_resend_of_a_command_that_was_taken_is_a_success(tmp_path, climbs):
    """A resend refused because the first attempt (ACK lost) was taken: the takeoff shows as a climb
    within a few seconds, so the command succeeded (event ``command_resend_refused``). Without the
    climb the refusal stands."""
    vehicle = TakeoffOnALossyLink(10_000, climbs=climbs)  # the Rig's vehicle time at the start
    r = Rig(tmp_path, ap_link=vehicle, command_timeout_s=0.2, command_retries=3)
    z0 = -r.c.pilot.v.pos[2]

    def fly():
        return r.c.pilot.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, float("nan"), float("nan"), float("nan"), 12.0,
                           what="takeoff", done=lambda: -r.c.pilot.v.pos[2] > z0 + 0.5)
    if climbs:
        assert fly() == mavlink.MAV_RESULT_ACCEPTED
        ev = next(e for e in r.log.events if e["event"] == "command_resend_refused")
        assert ev["attempts"] == 2 and ev["result"] == "MAV_RESULT_FAILED"
    else:
        with pytest.raises(ap.CommandRefused, match="takeoff: refused by the autopilot"):
            fly()
        assert "command_resend_refused" not in r.events()
    assert [m.confirmation for m in vehicle.sent if m.get_type() == "COMMAND_LONG"] == [0, 1]


def test_refused_mode_change_is_reported_not_looped(tmp_path):
    r = Rig(tmp_path)
    r.ap.clear()
    p = r.c.pilot.start_command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0)
    r.feed(wire(mavlink.MAVLink_command_ack_message(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_RESULT_DENIED)))
    assert p.done and p.result == mavlink.MAV_RESULT_DENIED
    with pytest.raises(ap.CommandRefused, match="DENIED"):
        r.c.pilot.check_result(p, "mode change to OFFBOARD")
    r.advance(5.0)
    assert [m.get_type() for m in r.ap.sent].count("COMMAND_LONG") == 1


def test_param_set_is_resent_like_a_command_until_param_value(tmp_path):
    r = Rig(tmp_path, command_timeout_s=0.02, command_retries=2)
    r.ap.clear()
    p = r.c.pilot.start_param_set("MIS_TAKEOFF_ALT", 11.0)
    r.advance(0.05)  # 50 ms of wall time: the first resend is due
    r.feed(wire(mavlink.MAVLink_param_value_message(b"MIS_TAKEOFF_ALT", 11.0, mavlink.MAV_PARAM_TYPE_REAL32, 1, 0)))
    sets = [m for m in r.ap.sent if m.get_type() == "PARAM_SET"]
    assert p.done and not p.timed_out and len(sets) == 2 and sets[0].param_value == 11.0
    q = r.c.pilot.start_param_set("MPC_XY_VEL_MAX", 12.0)  # never answered
    r.advance(3.0)
    assert q.done and q.timed_out and q.attempts == 3
    assert [m.param_id for m in r.ap.sent if m.get_type() == "PARAM_SET"].count("MPC_XY_VEL_MAX") == 3


def statustext(text, severity=mavlink.MAV_SEVERITY_CRITICAL):
    return wire(mavlink.MAVLink_statustext_message(severity, text.encode()))


def test_pilot_switch_to_the_fallback_mode_during_a_stream_pause_leaves_the_companion_passive(tmp_path):
    """Our stream paused (this process was not scheduled) and the backlog shows POSCTL, but PX4
    reported no failsafe (HEARTBEAT system_status ACTIVE, no "Failsafe activated"): a pilot chose
    Position during the pause. The companion goes passive and never re-enters OFFBOARD."""
    r = Rig(tmp_path)
    posctl = ap.px4_mode("POSCTL")
    r.advance(1.0)
    _stall_then_backlog(r, (r.mode, r.mode, posctl))
    assert "pilot_override" in r.events() and "failsafe_mode_lost" not in r.events()
    assert r.state is State.PASSIVE and r.c.pilot.control.taken_over
    ev = next(e for e in r.log.events if e["event"] == "pilot_override")
    assert "no failsafe reported" in ev["reason"]
    r.ap.clear()
    r.advance(5.0, mode=posctl)
    assert set(r.ap.types()) <= {"HEARTBEAT"}  # no setpoint, no DO_SET_MODE


def test_failsafe_statustext_alone_is_enough_to_read_the_fallback(tmp_path):
    """PX4's "Failsafe activated" STATUSTEXT, sent when it fell back during our pause, tells the
    fallback apart even where the HEARTBEAT's status is not CRITICAL (yet)."""
    r = Rig(tmp_path)
    posctl = ap.px4_mode("POSCTL")
    r.advance(1.0)
    t0 = r.t_ms
    r.wall += 3 / SPEEDUP
    r.t_ms = t0 + 3000
    backlog = queued(t0, (r.mode, r.mode, posctl))
    r.feed(*backlog[:4], statustext("Failsafe activated"), *backlog[4:])
    assert "failsafe_mode_lost" in r.events() and "pilot_override" not in r.events()
    assert r.state is State.RESUMING


def test_failsafe_text_from_before_the_pause_does_not_count(tmp_path):
    """A failsafe report older than the pause says nothing about this mode change."""
    r = Rig(tmp_path)
    posctl = ap.px4_mode("POSCTL")
    r.feed(statustext("Failsafe activated"))
    r.advance(2.0)
    _stall_then_backlog(r, (r.mode, r.mode, posctl))
    assert "pilot_override" in r.events() and r.state is State.PASSIVE


def test_link_back_in_the_fallback_mode_without_a_failsafe_report_is_a_pilot(tmp_path):
    """A link glitch is exactly when a pilot takes over: back from a link loss in POSCTL with PX4
    reporting no failsafe, the companion stays passive rather than re-enter OFFBOARD over them."""
    r = Rig(tmp_path)
    posctl = ap.px4_mode("POSCTL")
    r.advance(3.0, hb=False, pos=False)
    assert r.state is State.LINK_LOST
    r.ap.clear()
    r.feed(heartbeat(posctl), position(r.t_ms))
    r.advance(5.0, mode=posctl)
    assert r.state is State.PASSIVE and r.c.pilot.control.taken_over and "failsafe_resume_wait" not in r.events()
    assert set(r.ap.types()) <= {"HEARTBEAT"}


def test_ruav_position_far_from_its_cell_is_reported_once(tmp_path):
    """An rUAV's GLOBAL_POSITION_INT, through the autopilot's EKF origin, against its cell: at its
    cell's centre nothing is said; 10 m off, ruav_position_mismatch, once."""
    import math

    from companion.core import grid
    from companion.preflight import PreArm

    r = Rig(tmp_path)
    origin = grid.GlobalOrigin(47.397742, 8.545594, 488.0)
    r.c.pilot.pre_arm = PreArm(origin=origin)
    sysid = r.m.deployment.ruav_system_ids[0]
    cell = grid.cell_index(*r.m.ruav_cells[0], r.m.grid.cols)
    n, e, _ = r.c.table.setpoints[cell]

    def at(north, east):
        lat = origin.lat_deg + math.degrees(north / grid.PX4_EARTH_RADIUS_M)
        lon = origin.lon_deg + math.degrees(east / (grid.PX4_EARTH_RADIUS_M * math.cos(math.radians(origin.lat_deg))))
        return wire(mavlink.MAVLink_global_position_int_message(r.t_ms, round(lat * 1e7), round(lon * 1e7),
                                                                 498000, 10000, 0, 0, 0, 0), sysid)
    r.feed_ruav(at(n, e))
    assert "ruav_position_mismatch" not in r.events()
    r.feed_ruav(at(n + 10.0, e), at(n + 12.0, e))
    ev = [x for x in r.log.events if x["event"] == "ruav_position_mismatch"]
    assert len(ev) == 1 and ev[0]["sysid"] == sysid and ev[0]["off_m"] == pytest.approx(10.0, abs=0.05)
