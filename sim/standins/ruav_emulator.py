"""rUAV telemetry emulator: the mission's hotspot drones as MAVLink systems (``tuav ruavs``).

Each rUAV hovers at its cell centre at ``deployment.ruav_altitude_m`` and reports HEARTBEAT and
BATTERY_STATUS at 1 Hz of *vehicle* time (docs/protocol.md). Its battery drains at the
consumption power and harvests the Friis power (``companion.core.power.received_power_w``) for the
real 3-D distance to where the charger actually is, read from the vehicle's LOCAL_POSITION_NED.

Two parts:

* :class:`BatteryIntegrator` is pure (no I/O): it takes timestamped charger positions and
  integrates every rUAV's battery over vehicle time, piecewise between samples (position linear
  between samples, power by Simpson's rule), starting exactly at the episode start ``t0`` even
  when that is learnt late (it keeps a short history of samples). An rUAV that crosses the
  reserve leaves at the interpolated crossing time, as in docs/model.md.
* :class:`RuavEmulator` is the process: it reads the vehicle link, answers to ``EP_START`` on the
  rUAV link, sends the rUAVs' telemetry and, when an rUAV leaves, its ``LEFT_S`` flying time.
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections import deque
from dataclasses import dataclass

import numpy as np

from companion import lockstep
from companion.core import grid
from companion.core.power import received_power_w
from companion.framing import split_frames
from companion.mavlink import mavlink, mavutil, text_field
from companion.progress import printer
from companion.ruav_telemetry import battery_status_fields
from companion.waiting import wait_readable

GONE_REPORTS = 3  # EMERGENCY reports (1 Hz) an rUAV sends after leaving, then it falls silent
HISTORY_S = 120.0  # vehicle seconds of charger samples kept, to start integrating at a past t0
TRACE_POINTS = 256  # integrated segment ends kept for battery_at (~12 s of 20 Hz position samples)
EMULATOR_SYSID = 245  # our own id on the vehicle link (to request LOCAL_POSITION_NED's rate)
EMULATOR_COMPID = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER2


# ---------------------------------------------------------------- physics (pure)


@dataclass
class RuavBattery:
    """One rUAV's battery as the emulator integrates it."""

    system_id: int
    position_ned: tuple[float, float, float]
    initial_wh: float
    battery_wh: float
    live: bool = True
    harvested_wh: float = 0.0
    flying_time_s: float | None = None  # since t0, set when it leaves
    left_vehicle_s: float | None = None  # vehicle time of the crossing


def ruav_positions_ned(mission) -> np.ndarray:
    """float64 [n, 3]: each rUAV's local-NED position: its cell's setpoint, at the rUAV altitude."""
    out = np.empty((mission.n_ruavs, 3))
    for i, cell in enumerate(mission.ruav_cell_indices):
        x, y, _ = grid.cell_setpoint_ned(mission, cell)
        out[i] = (x, y, -mission.deployment.ruav_altitude_m)
    return out


@dataclass
class _Sample:
    t_s: float
    pos: np.ndarray  # [3]


class BatteryIntegrator:
    """Every rUAV's battery over vehicle time, from timestamped charger positions."""

    def __init__(self, mission, battery_wh):
        b = [float(x) for x in battery_wh]
        if len(b) != mission.n_ruavs:
            raise ValueError(f"expected {mission.n_ruavs} batteries, got {len(b)}")
        self.mission = mission
        self.capacity_wh = mission.battery.capacity_wh
        self.consumption_w = mission.battery.consumption_w
        self.reserve_wh = mission.battery.reserve_wh
        self.ruav_pos = ruav_positions_ned(mission)
        pos = self.ruav_pos
        self.ruavs = [RuavBattery(int(sid), tuple(pos[i]), b[i], b[i])
                      for i, sid in enumerate(mission.deployment.ruav_system_ids)]
        self.t0_s: float | None = None
        self._history: deque[_Sample] = deque()
        self._frontier: _Sample | None = None  # integrated up to here (only once started)
        self._frontier_pr: np.ndarray | None = None
        # (vehicle time, batteries) at the ends of the latest integrated segments: a report stamped with
        # a whole second interpolates in them even when position samples came in a burst after it.
        self._trace: deque[tuple[float, list[float]]] = deque(maxlen=TRACE_POINTS)

    # -- inputs

    def power_w(self, pos) -> np.ndarray:
        """Received power of every rUAV [n] with the charger at local-NED ``pos``.

        (D) The distance is floored at ``radio.separation_m``: the model's charger is never closer
        than that (it flies h above the rUAVs), and a charger descending through an rUAV's altitude
        (landing while rUAVs still fly) would otherwise receive an unbounded Friis power.
        """
        d = np.sqrt(((self.ruav_pos - np.asarray(pos, dtype=np.float64)) ** 2).sum(axis=1))
        return received_power_w(self.mission, np.maximum(d, self.mission.radio.separation_m))

    def add_sample(self, t_s: float, pos) -> None:
        """A charger position at vehicle time ``t_s``; older-than-last samples are ignored."""
        p = np.asarray(pos, dtype=np.float64)
        if self._history and t_s <= self._history[-1].t_s:
            return
        s = _Sample(float(t_s), p)
        self._history.append(s)
        while self._history and self._history[0].t_s < t_s - HISTORY_S:
            self._history.popleft()
        if self.t0_s is None:
            return
        if self._frontier is None:
            self._try_open_frontier()
            return
        self._integrate_to(s)

    def start(self, t0_s: float) -> None:
        """The episode started at vehicle time ``t0_s``: drain from then on (also if that is past)."""
        if self.t0_s is not None:
            return
        self.t0_s = float(t0_s)
        self._try_open_frontier()

    def _try_open_frontier(self) -> None:
        h = list(self._history)
        t0 = self.t0_s
        if not h or h[-1].t_s < t0:
            return  # t0 is ahead of every sample: open when a later one arrives
        # The charger's position at t0, interpolated between the samples around it.
        k = next(i for i, s in enumerate(h) if s.t_s >= t0)
        if k == 0:
            start = _Sample(t0, h[0].pos)  # no sample before t0: hold the first one
        else:
            a, b = h[k - 1], h[k]
            f = (t0 - a.t_s) / (b.t_s - a.t_s)
            start = _Sample(t0, a.pos + f * (b.pos - a.pos))
        self._frontier = start
        self._frontier_pr = self.power_w(start.pos)
        for s in h[k:]:
            self._integrate_to(s)

    def _integrate_to(self, s: _Sample) -> None:
        a = self._frontier
        dt = s.t_s - a.t_s
        if dt <= 0:
            return
        if not self._trace or self._trace[-1][0] < a.t_s:
            self._trace.append((a.t_s, [r.battery_wh for r in self.ruavs]))
        p0 = self._frontier_pr
        pm = self.power_w(0.5 * (a.pos + s.pos))
        p1 = self.power_w(s.pos)
        mean_pr = (p0 + 4.0 * pm + p1) / 6.0  # Simpson's rule over the segment, W
        for i, r in enumerate(self.ruavs):
            if not r.live:
                continue
            pr = float(mean_pr[i])
            after = min(self.capacity_wh, r.battery_wh + (pr - self.consumption_w) * dt / 3600.0)
            if after < self.reserve_wh:
                # Leaves at the interpolated crossing time, harvests only until then (docs/model.md).
                tau = (r.battery_wh - self.reserve_wh) / (self.consumption_w - pr) * 3600.0
                tau = min(max(tau, 0.0), dt)
                r.harvested_wh += pr * tau / 3600.0
                r.battery_wh = self.reserve_wh
                r.live = False
                r.left_vehicle_s = a.t_s + tau
                r.flying_time_s = r.left_vehicle_s - self.t0_s
            else:
                r.harvested_wh += pr * dt / 3600.0
                r.battery_wh = after
        self._frontier = s
        self._frontier_pr = p1
        self._trace.append((s.t_s, [r.battery_wh for r in self.ruavs]))

    # -- outputs

    def battery_at(self, t_s: float) -> list[float]:
        """Every rUAV's battery at vehicle time ``t_s``, linear within the integrated segment holding it
        (one of the last TRACE_POINTS), else the latest: so a report stamped with a whole second
        carries the battery of that second."""
        now = [r.battery_wh for r in self.ruavs]
        tr = self._trace
        if len(tr) < 2 or not (tr[0][0] <= t_s < tr[-1][0]):
            return now
        k = next(i for i in range(len(tr) - 1, 0, -1) if tr[i - 1][0] <= t_s)  # newest first: it is near the end
        (t_a, b_a), (t_b, b_b) = tr[k - 1], tr[k]
        f = (t_s - t_a) / (t_b - t_a)
        return [max(self.reserve_wh, x + f * (y - x)) if r.live or r.left_vehicle_s is None or t_s < r.left_vehicle_s
                else self.reserve_wh for x, y, r in zip(b_a, b_b, self.ruavs)]

    @property
    def started(self) -> bool:
        return self.t0_s is not None

    @property
    def all_gone(self) -> bool:
        return not any(r.live for r in self.ruavs)

    def summary(self) -> dict:
        return {
            "t0_s": self.t0_s,
            "ruavs": [{
                "system_id": r.system_id,
                "initial_wh": r.initial_wh,
                "battery_wh": r.battery_wh,
                "live": r.live,
                "harvested_wh": r.harvested_wh,
                "flying_time_min": None if r.flying_time_s is None else r.flying_time_s / 60.0,
                "left_vehicle_s": r.left_vehicle_s,
            } for r in self.ruavs],
            "harvested_wh": sum(r.harvested_wh for r in self.ruavs),
        }


def initial_batteries_from_seed(mission, seed: int) -> tuple[np.ndarray, int]:
    """Initial batteries and start cell for ``seed``: episode 0 of the evaluator's conditions stream
    (``sim.evaluate.charger.sample_conditions``), so ``tuav ruavs --seed S`` and ``tuav demo --seed S`` start
    from what the offline tools draw for that seed."""
    from sim.evaluate.charger import sample_conditions

    c = sample_conditions(mission, 1, seed)
    return c.battery_wh[0].copy(), int(c.start_cell[0])


# ---------------------------------------------------------------- the process


@dataclass
class Counters:
    vehicle_messages: int = 0
    position_samples: int = 0
    bad_data: int = 0
    bad_values: int = 0  # decoded messages with impossible values (NaN position, ...)
    other_systems: int = 0
    link_messages: int = 0
    reports_sent: int = 0
    skipped: int = 0  # vehicle frames of ids the emulator does not use, not decoded
    errors: int = 0

    def as_dict(self) -> dict:
        return dict(self.__dict__)


@dataclass
class _Reporter:
    """Per-rUAV MAVLink sender on the shared rUAV link (own sequence numbers and signing stream)."""

    mav: object
    gone_reports_left: int = GONE_REPORTS


@dataclass
class EmulatorConfig:
    vehicle_url: str
    link_url: str
    speedup: float = 1.0
    position_rate_hz: float = 25.0
    signing_key: bytes | None = None
    max_wall_s: float | None = None  # stop after this long (tests); None: until all rUAVs left
    lockstep: bool = False  # answer the vehicle's TIMESYNC ticks; read the rUAV link only at a tick
    log: object = None  # a text stream for progress lines (None: stderr)


class RuavEmulator:
    def __init__(self, mission, battery_wh, cfg: EmulatorConfig):
        self.mission = mission
        self.cfg = cfg
        self.integrator = BatteryIntegrator(mission, battery_wh)
        self.counters = Counters()
        self.vehicle_sysid: int | None = None
        self.vehicle_s: float | None = None  # latest vehicle time seen
        self._next_report_s: float | None = None
        self._interval_requests = 0
        self._last_interval_request_wall = -1e9
        self._last_own_heartbeat_wall = -1e9
        self._rate_ok = False
        self._first_sample_wall: float | None = None
        self._tick_request = None  # lockstep: the vehicle's TIMESYNC request not answered yet
        self._last_tick_ns: int | None = None  # ... and the last one answered
        self.events: list[dict] = []
        self.track = {"max_outside_grid_m": 0.0, "min_altitude_m": math.inf, "max_altitude_m": -math.inf}
        self._log = cfg.log if cfg.log is not None else sys.stderr
        self._print = printer(self._prefix, self._log)

        self.vehicle = mavutil.mavlink_connection(cfg.vehicle_url, source_system=EMULATOR_SYSID,
                                                  source_component=EMULATOR_COMPID)
        self.link = mavutil.mavlink_connection(cfg.link_url, source_system=mission.deployment.ruav_system_ids[0],
                                               source_component=1)
        self.reporters = [_Reporter(mavlink.MAVLink(self.link, srcSystem=int(sid), srcComponent=1))
                          for sid in mission.deployment.ruav_system_ids]
        for r in self.reporters:
            r.mav.robust_parsing = True
        if cfg.signing_key is not None:
            from companion.signing import enable_signing, sign_encoder

            enable_signing(self.vehicle, cfg.signing_key)
            enable_signing(self.link, cfg.signing_key)
            for r in self.reporters:
                sign_encoder(r.mav, cfg.signing_key, self.link.mav.signing.link_id)

    # -- logging

    def say(self, text: str) -> None:
        self._print(text)

    def _prefix(self) -> str:
        return f"[ruavs t={'-' if self.vehicle_s is None else f'{self.vehicle_s:8.2f}'}] "

    def _event(self, kind: str, **data) -> None:
        ev = {"t_vehicle_s": self.vehicle_s, "event": kind, **data}
        self.events.append(ev)
        self.say(f"{kind} {json.dumps(data, sort_keys=True)}")

    # -- vehicle link

    def _handle_vehicle(self, msg) -> None:
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            self.counters.bad_data += 1
            return
        if self.cfg.lockstep and lockstep.is_request(msg):
            if msg.ts1 == self._last_tick_ns:  # asked again (our answer was late or lost): answer, nothing else
                self.vehicle.mav.send(lockstep.reply(msg, lockstep.tick_ns(self.vehicle_s or 0.0)))
            else:
                self._tick_request = msg  # answered once this tick's work is done (run)
            return
        self.counters.vehicle_messages += 1
        src = msg.get_srcSystem()
        if mtype == "HEARTBEAT" and self.vehicle_sysid is None:
            if msg.autopilot != mavlink.MAV_AUTOPILOT_INVALID and msg.type not in (
                    mavlink.MAV_TYPE_GCS, mavlink.MAV_TYPE_ONBOARD_CONTROLLER):
                self.vehicle_sysid = src
                self._event("vehicle", system_id=src, autopilot=int(msg.autopilot))
            return
        if self.vehicle_sysid is None or src != self.vehicle_sysid:
            self.counters.other_systems += 1
            return
        if mtype == "LOCAL_POSITION_NED":
            pos = (msg.x, msg.y, msg.z)
            if not all(isinstance(v, float) and math.isfinite(v) and abs(v) < 1e6 for v in pos):
                self.counters.bad_values += 1
                return
            t_s = msg.time_boot_ms / 1000.0
            if self.vehicle_s is not None and t_s < self.vehicle_s - 5.0:
                self.counters.bad_values += 1  # time ran backwards: another boot? ignore
                return
            self.counters.position_samples += 1
            if self._first_sample_wall is None:
                self._first_sample_wall = time.monotonic()
            self.integrator.add_sample(t_s, pos)
            if self.integrator.started and t_s >= self.integrator.t0_s and not self.integrator.all_gone:
                self._track(pos)
            self._advance_clock(t_s)
        elif (mtype == "COMMAND_ACK" and msg.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
              and msg.result == mavlink.MAV_RESULT_ACCEPTED and not self._rate_ok):
            self._rate_ok = True
            self._event("position_rate", hz=self.cfg.position_rate_hz)

    def _maybe_request_rate(self, now_wall: float) -> None:
        if self.vehicle_sysid is None or self._rate_ok or self._interval_requests >= 10:
            return
        if now_wall - self._last_interval_request_wall < 1.0:
            return
        self._last_interval_request_wall = now_wall
        self._interval_requests += 1
        self.vehicle.mav.command_long_send(
            self.vehicle_sysid, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
            mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 1e6 / self.cfg.position_rate_hz, 0, 0, 0, 0, 0)

    def _own_heartbeat(self, now_wall: float) -> None:
        # Lets an autopilot port that streams only after hearing from a peer (PX4 UDP) start sending.
        if now_wall - self._last_own_heartbeat_wall >= 1.0:
            self._last_own_heartbeat_wall = now_wall
            self.vehicle.mav.heartbeat_send(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID,
                                            0, 0, mavlink.MAV_STATE_ACTIVE)

    def _track(self, pos) -> None:
        """How far the charger strayed from the grid (horizontally) and its altitude band, during the episode."""
        g, d = self.mission.grid, self.mission.deployment
        n0, e0 = d.origin_ned_m
        dn = max(n0 - pos[0], 0.0, pos[0] - (n0 + g.rows * g.cell_size_m))
        de = max(e0 - pos[1], 0.0, pos[1] - (e0 + g.cols * g.cell_size_m))
        t = self.track
        t["max_outside_grid_m"] = max(t["max_outside_grid_m"], math.hypot(dn, de))
        t["min_altitude_m"] = min(t["min_altitude_m"], -pos[2])
        t["max_altitude_m"] = max(t["max_altitude_m"], -pos[2])

    # -- rUAV link

    def _handle_link(self, msg) -> None:
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            self.counters.bad_data += 1
            return
        self.counters.link_messages += 1
        if (mtype == "NAMED_VALUE_INT" and text_field(msg.name) == "EP_START" and msg.value == 1
                and not self.integrator.started):
            t0 = msg.time_boot_ms / 1000.0
            self.integrator.start(t0)
            self._event("episode_start", t0_s=t0, batteries_wh=[round(r.initial_wh, 4) for r in self.integrator.ruavs])

    # -- telemetry out

    def _advance_clock(self, t_s: float) -> None:
        self.vehicle_s = t_s if self.vehicle_s is None else max(self.vehicle_s, t_s)
        if self._next_report_s is None:
            self._next_report_s = math.floor(t_s) + 1.0
            self._send_reports(t_s)
            return
        if self.vehicle_s >= self._next_report_s:
            # Report the battery of the whole second just passed (the companion decides at t0 + k*T,
            # t0 on a whole second), interpolated within the last position sample interval.
            report_s = math.floor(self.vehicle_s)
            self._next_report_s = report_s + 1.0
            self._send_reports(report_s)

    def _send_reports(self, report_s: float) -> None:
        b = self.mission.battery
        now_ms = round((self.vehicle_s or 0.0) * 1000.0)
        at = self.integrator.battery_at(report_s)
        for r, rep, battery_wh in zip(self.integrator.ruavs, self.reporters, at):
            if self.integrator.started:
                # The episode record (docs/protocol.md), so that a companion restarted mid-episode
                # resumes this episode: its start t0 and this rUAV's battery then; LEFT_S once gone.
                rep.mav.named_value_int_send(round(self.integrator.t0_s * 1000.0) & 0xFFFFFFFF, b"EP_T0", 1)
                rep.mav.named_value_float_send(now_ms & 0xFFFFFFFF, b"EP_B0", float(r.initial_wh))
            if not r.live:
                if rep.gone_reports_left <= 0:
                    rep.mav.named_value_float_send(now_ms & 0xFFFFFFFF, b"LEFT_S", float(r.flying_time_s))
                    continue  # fallen silent (but for the record)
                if rep.gone_reports_left == GONE_REPORTS:
                    self._event("ruav_left", system_id=r.system_id, flying_time_s=round(r.flying_time_s, 3),
                                harvested_wh=round(r.harvested_wh, 5))
                rep.gone_reports_left -= 1
            state = mavlink.MAV_STATE_EMERGENCY if not r.live else mavlink.MAV_STATE_ACTIVE
            rep.mav.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_GENERIC,
                                   mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 0, state)
            rep.mav.battery_status_send(**battery_status_fields(battery_wh, b.capacity_wh, b.consumption_w,
                                                                gone=not r.live))
            if not r.live:
                rep.mav.named_value_float_send(now_ms & 0xFFFFFFFF, b"LEFT_S", float(r.flying_time_s))
            self.counters.reports_sent += 1

    @property
    def finished(self) -> bool:
        return self.integrator.all_gone and all(rep.gone_reports_left <= 0 for rep in self.reporters)

    # -- main loop

    def run(self) -> dict:
        wall0 = time.monotonic()
        conns = [(self.vehicle, self._handle_vehicle), (self.link, self._handle_link)]
        while not self.finished:
            now = time.monotonic()
            if self.cfg.max_wall_s is not None and now - wall0 > self.cfg.max_wall_s:
                self._event("stopped", reason="max_wall_s")
                break
            if not self.cfg.lockstep:  # (in lockstep: at each tick, timed by vehicle time)
                self._own_heartbeat(now)
                self._maybe_request_rate(now)
            # lockstep: the rUAV link is read at a tick only, so its waiting input must not end the wait
            # (it would spin until the next tick: measured, 44 wake-ups a tick)
            wait_readable([getattr(c, "fd", None) for c, _ in conns
                           if not (c is self.link and self.cfg.lockstep and self._tick_request is None)], 0.05,
                          idle_s=0.01)
            for conn, handler in conns:
                if conn is self.link and self.cfg.lockstep and self._tick_request is None:
                    continue  # lockstep: the companion's messages are read at a tick, in one go
                if conn is self.vehicle and isinstance(conn, mavutil.mavudp):
                    self._drain_udp_vehicle(handler)
                    continue
                for _ in range(2000):  # bounded: a flood cannot starve the other link
                    try:
                        msg = conn.recv_msg()
                    except Exception as e:  # noqa: BLE001 - hostile bytes must never kill the emulator
                        self._error(f"receive error ignored: {type(e).__name__}: {e}")
                        break
                    if msg is None:
                        break
                    self._dispatch(handler, msg)
            if self._tick_request is not None:
                self._own_heartbeat(self.vehicle_s or 0.0)
                self._maybe_request_rate(self.vehicle_s or 0.0)
                self.vehicle.mav.send(lockstep.reply(self._tick_request, lockstep.tick_ns(self._next_due_s())))
                self._last_tick_ns = self._tick_request.ts1
                self._tick_request = None
        if self.finished:
            self._event("all_left")
        if self.cfg.lockstep:
            self.vehicle.mav.send(lockstep.goodbye())  # the vehicle goes on (landing) without us
        return self.summary()

    def _next_due_s(self) -> float:
        """Lockstep: the vehicle time before which we have nothing to send (companion.lockstep):
        our next battery report's whole second, once the rate is set and the clock runs; until
        then the tick's own time (ask again next tick)."""
        now = self.vehicle_s or 0.0
        if self._next_report_s is None or not self._rate_ok:
            return now
        return max(now, self._next_report_s)

    def _error(self, text: str) -> None:
        self.counters.errors += 1
        if self.counters.errors <= 5:
            self.say(text)

    def _dispatch(self, handler, msg) -> None:
        try:
            handler(msg)
        except Exception as e:  # noqa: BLE001 - nor can a message with odd values
            self._error(f"message ignored ({msg.get_type()}): {type(e).__name__}: {e}")

    def _drain_udp_vehicle(self, handler) -> None:
        """Read the vehicle's datagrams raw and decode only the frames the emulator uses.

        An autopilot streams ~40 message types; at speed-up 100 that is thousands of frames per wall
        second, and decoding each costs more than everything else the emulator does. Frames of other
        ids are skipped by their header (counted); those it uses go through pymavlink's parser
        whole (CRC and, with a key, signature checked). Junk and truncated frames count as bad data.
        """
        for _ in range(2000):
            try:
                data = self.vehicle.recv()
            except OSError as e:
                self._error(f"receive error ignored: {e}")
                return
            if not data:
                return
            for msgid, frame in split_frames(data):
                if msgid is None:
                    self.counters.bad_data += 1
                    continue
                if msgid not in VEHICLE_MSG_IDS:
                    self.counters.skipped += 1
                    continue
                try:
                    msgs = self.vehicle.mav.parse_buffer(frame) or []
                except Exception as e:  # noqa: BLE001 - hostile bytes must never kill the emulator
                    self._error(f"receive error ignored: {type(e).__name__}: {e}")
                    continue
                for m in msgs:
                    self._dispatch(handler, m)

    def summary(self) -> dict:
        out = self.integrator.summary()
        out["cpu_s"] = round(time.process_time(), 3)
        out["counters"] = self.counters.as_dict()
        out["vehicle_s"] = self.vehicle_s
        out["events"] = self.events
        out["charger_track"] = {k: (None if math.isinf(v) else round(v, 3)) for k, v in self.track.items()}
        if self.cfg.signing_key is not None:
            from companion.signing import signing_counts

            out["signing"] = {"vehicle": signing_counts(self.vehicle), "link": signing_counts(self.link)}
        return out

    def close(self) -> None:
        for c in (self.vehicle, self.link):
            try:
                c.close()
            except OSError as e:
                self.say(f"closing a link: {e}")


VEHICLE_MSG_IDS = frozenset({mavlink.MAVLINK_MSG_ID_HEARTBEAT, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                             mavlink.MAVLINK_MSG_ID_COMMAND_ACK, mavlink.MAVLINK_MSG_ID_TIMESYNC})
