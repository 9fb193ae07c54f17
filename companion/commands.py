"""The requests a pilot has sent its autopilot and not yet seen answered, each resent a bounded
number of times: COMMAND_LONG (answered by COMMAND_ACK), PARAM_SET (answered by PARAM_VALUE).

Nothing here blocks or reads a link: the pilot (companion.pilot) hands in the answers it receives
and calls :meth:`CommandQueue.retry` from its loop, the one retry loop; a wait for an answer is a
loop of the companion's ``spin``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from companion import autopilot as ap
from companion.mavlink import command_name, mavlink, result_name

MAX_IN_PROGRESS_S = 30.0  # wall: a command answered IN_PROGRESS for longer counts as unanswered


@dataclass
class Pending:
    """A request awaiting its answer (times are the companion's timer: wall time, vehicle time in
    lockstep): a COMMAND_LONG (``cmd`` its MAV_CMD) or a PARAM_SET (``cmd`` = ``("PARAM_SET", name)``)."""

    cmd: int | tuple[str, str]
    params: tuple[float, ...]
    attempts: int = 0
    sent_wall: float = 0.0
    result: int | None = None
    first_wall: float = 0.0
    done: bool = False
    timed_out: bool = False


class CommandQueue:
    """The pending requests of one autopilot link. ``send(msg)`` puts a message on the link,
    ``target()`` is the autopilot's (system, component), ``timer()`` the companion's timer."""

    def __init__(self, own_sysid: int, failsafe, send: Callable, target: Callable[[], tuple[int, int]],
                 timer: Callable[[], float]):
        self.own_sysid = own_sysid
        self.failsafe = failsafe
        self.send = send
        self.target = target
        self.timer = timer
        self.pending: dict[int | tuple[str, str], Pending] = {}

    def start_command(self, cmd: int, *params: float, send_now: bool = True) -> Pending:
        """A COMMAND_LONG; ``send_now`` False (the link is lost): the first attempt waits for
        :meth:`retry` to find the link back."""
        p7 = tuple(float(x) for x in params) + (0.0,) * (7 - len(params))
        return self._start(Pending(cmd, p7, first_wall=self.timer()), send_now)

    def start_param_set(self, name: str, value: float, send_now: bool = True) -> Pending:
        """PARAM_SET ``name`` (REAL32), resent like a command until a PARAM_VALUE of it arrives."""
        return self._start(Pending(("PARAM_SET", name), (float(value),), first_wall=self.timer()), send_now)

    def _start(self, p: Pending, send_now: bool) -> Pending:
        self.pending[p.cmd] = p
        if send_now:
            self._send(p, self.timer())
        else:
            p.sent_wall = -math.inf
        return p

    def on_ack(self, msg) -> None:
        if getattr(msg, "target_system", 0) not in (0, self.own_sysid):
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

    def on_param_value(self, msg) -> None:
        p = self.pending.get(("PARAM_SET", msg.param_id))
        if p is not None and not p.done:
            p.result = mavlink.MAV_RESULT_ACCEPTED
            p.done = True

    def _send(self, p: Pending, wall: float) -> None:
        sysid, compid = self.target()
        if isinstance(p.cmd, tuple):
            msg = mavlink.MAVLink_param_set_message(sysid, compid, p.cmd[1].encode(), p.params[0],
                                                    mavlink.MAV_PARAM_TYPE_REAL32)
        else:
            msg = mavlink.MAVLink_command_long_message(sysid, compid, p.cmd, min(p.attempts, 255), *p.params)
        p.attempts += 1
        p.sent_wall = wall
        self.send(msg)

    def retry(self, wall: float, may_command: bool) -> None:
        f = self.failsafe
        for p in self.pending.values():
            if p.done or wall - p.sent_wall < f.command_timeout_s:
                continue
            if not may_command:
                # no resend while we may not command (link lost, passive); a link back within the
                # command's whole window (all its attempts) lets the resends go on: one lost HEARTBEAT
                # during the takeoff must not fail the flight
                if wall - p.first_wall > (f.command_retries + 1) * f.command_timeout_s:
                    p.done = p.timed_out = True
            elif p.attempts <= f.command_retries:
                self._send(p, wall)
            else:
                p.done = p.timed_out = True

    def check_result(self, p: Pending, what: str) -> int:
        """The request's result if accepted; raises CommandTimeout / CommandRefused otherwise."""
        name = what or command_name(p.cmd)
        if p.timed_out:
            f = self.failsafe
            raise ap.CommandTimeout(f"{name}: no COMMAND_ACK from the autopilot after {p.attempts} attempts "
                                    f"({f.command_timeout_s} s each; failsafe.command_retries={f.command_retries})")
        if p.result != mavlink.MAV_RESULT_ACCEPTED:
            raise ap.CommandRefused(f"{name}: refused by the autopilot ({result_name(p.result)})")
        return p.result
