"""The companion's requests to the autopilot, each resent a bounded number of times until answered:
COMMAND_LONG (answered by COMMAND_ACK), PARAM_SET (answered by PARAM_VALUE); mode changes.

A mixin of :class:`companion.runner.Companion`: it uses the companion's vehicle (``self.v``), mission
(``self.m``), loop (``self.spin``, ``self.wait_for``) and event log, and keeps the requests awaiting
an answer in ``self.pending``. Nothing blocks: a wait is a loop of ``spin``, which calls
``_retry_commands``, the one retry loop.
"""

from __future__ import annotations

from dataclasses import dataclass

from companion import autopilot as ap
from companion.mavlink import command_name, mavlink, result_name

MAX_IN_PROGRESS_S = 30.0  # wall: a command answered IN_PROGRESS for longer counts as unanswered
RESEND_EFFECT_S = 3.0  # vehicle: how long a refused resend's effect may take to show (a takeoff: 0.5 m up)


@dataclass
class Pending:
    """A request awaiting its answer (times are the companion's timer: wall time, vehicle time in
    lockstep): a COMMAND_LONG (``cmd``
    its MAV_CMD) or a PARAM_SET (``cmd`` = ``("PARAM_SET", name)``)."""

    cmd: int | tuple[str, str]
    params: tuple[float, ...]
    attempts: int = 0
    sent_wall: float = 0.0
    result: int | None = None
    first_wall: float = 0.0
    done: bool = False
    timed_out: bool = False


class CommandsMixin:
    def _handle_ack(self, msg) -> None:
        if getattr(msg, "target_system", 0) not in (0, self.opts.sysid):
            return
        p = self.pending.get(msg.command)
        if p is None or p.done:
            return
        if msg.result == mavlink.MAV_RESULT_IN_PROGRESS:
            if self.timer() - p.first_wall < MAX_IN_PROGRESS_S:
                p.sent_wall = self.timer()  # keep waiting (bounded)
            return
        p.result = msg.result
        p.done = True

    def start_command(self, cmd: int, *params: float) -> Pending:
        p7 = tuple(float(x) for x in params) + (0.0,) * (7 - len(params))
        p = Pending(cmd, p7, first_wall=self.timer())
        self.pending[cmd] = p
        self._send_command(p, self.timer())
        return p

    def start_param_set(self, name: str, value: float) -> Pending:
        """PARAM_SET ``name`` (REAL32), resent like a command until a PARAM_VALUE of it arrives."""
        p = Pending(("PARAM_SET", name), (float(value),), first_wall=self.timer())
        self.pending[p.cmd] = p
        self._send_command(p, self.timer())
        return p

    def _param_value(self, msg) -> None:
        p = self.pending.get(("PARAM_SET", msg.param_id))
        if p is not None and not p.done:
            p.result = mavlink.MAV_RESULT_ACCEPTED
            p.done = True

    def _send_command(self, p: Pending, wall: float) -> None:
        if isinstance(p.cmd, tuple):
            msg = mavlink.MAVLink_param_set_message(self.v.sysid, self.v.compid, p.cmd[1].encode(), p.params[0],
                                                    mavlink.MAV_PARAM_TYPE_REAL32)
        else:
            msg = mavlink.MAVLink_command_long_message(self.v.sysid, self.v.compid, p.cmd, min(p.attempts, 255),
                                                       *p.params)
        p.attempts += 1
        p.sent_wall = wall
        self._send_ap(msg)

    def _retry_commands(self, wall: float) -> None:
        f = self.m.failsafe
        for p in self.pending.values():
            if p.done or wall - p.sent_wall < f.command_timeout_s:
                continue
            if not self.control.may_command:
                # no resend while we may not command (link lost, passive); a link back within the
                # command's whole window (all its attempts) lets the resends go on: one lost HEARTBEAT
                # during the takeoff must not fail the flight
                if wall - p.first_wall > (f.command_retries + 1) * f.command_timeout_s:
                    p.done = p.timed_out = True
            elif p.attempts <= f.command_retries:
                self._send_command(p, wall)
            else:
                p.done = p.timed_out = True

    def command(self, cmd: int, *params: float, what: str = "", done=None) -> int:
        """Send a COMMAND_LONG, wait for its ACK (bounded retries); raise on refusal or silence.
        ``done()``: the command's effect, seen in the telemetry (armed, the new mode): if every ACK
        was lost but the vehicle shows it, the command was taken (event ``command_ack_lost``); on
        a lossy link the ACKs and the resends can all be lost while the command itself got through."""
        p = self.start_command(cmd, *params)
        while not p.done:
            self.spin()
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

    def check_result(self, p: Pending, what: str) -> int:
        name = what or command_name(p.cmd)
        if p.timed_out:
            f = self.m.failsafe
            raise ap.CommandTimeout(f"{name}: no COMMAND_ACK from the autopilot after {p.attempts} attempts "
                                    f"({f.command_timeout_s} s each; failsafe.command_retries={f.command_retries})")
        if p.result != mavlink.MAV_RESULT_ACCEPTED:
            raise ap.CommandRefused(f"{name}: refused by the autopilot ({result_name(p.result)})")
        return p.result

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
