"""The companion's control state: one type, one transition function, one table.

Every state the companion can be in is a :class:`State`; every way between them is a row of
:data:`CONTROL_MOVES` or a step along :data:`STAGES` (docs/companion.md shows the same table).
:meth:`ControlState.go` is the only place the state changes: it refuses a move the table does not
list, keeps the invariants, and logs every transition with its reason (a ``control_state`` event).

Beside the state the machine remembers the *stage*: how far the flight has got (CONNECT, PREPARE,
TO_START, MISSION, ENDING, DONE). While the state is LINK_LOST, RESUMING or PASSIVE the stage
stays where it was (and may move on: an episode goes on being decided, and logged, while the link
is down); a link that comes back, or a resume that succeeds, returns the companion to its stage.

Invariants, kept here and nowhere else:

- PASSIVE is for ever: no setpoint stream, no command, no resume; only the stage moves on (to
  ENDING and DONE).
- Nothing is streamed or commanded in LINK_LOST.
- A resume attempt (:class:`Resume`) exists only while the state is RESUMING, and RESUMING only
  while flying (stage TO_START or MISSION).
"""

from __future__ import annotations

import enum
import itertools
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any


class State(enum.Enum):
    CONNECT = "CONNECT"  # HEARTBEATs only, until the autopilot and every rUAV have reported
    PREPARE = "PREPARE"  # message intervals, arm, take off, pre-stream, enter OFFBOARD/GUIDED
    TO_START = "TO_START"  # in control, flying to the start cell
    MISSION = "MISSION"  # in control, a decision every T s of vehicle time
    LINK_LOST = "LINK_LOST"  # the autopilot's HEARTBEAT is missing: command nothing
    RESUMING = "RESUMING"  # the autopilot fell back while we were away: stream, then re-enter the mode
    PASSIVE = "PASSIVE"  # someone else has the vehicle, or we gave up: never command again
    ENDING = "ENDING"  # land or hold
    DONE = "DONE"


# The flight's progress, in order; go() moves along it, one way.
STAGES: tuple[State, ...] = (State.CONNECT, State.PREPARE, State.TO_START, State.MISSION, State.ENDING,
                             State.DONE)
STAGE_REASONS: dict[State, str] = {
    State.PREPARE: "the autopilot and every rUAV reported",
    State.TO_START: "OFFBOARD/GUIDED confirmed by HEARTBEAT: in control",
    State.MISSION: "at the start cell: the episode starts",
    State.ENDING: "every rUAV has left",
    State.DONE: "landed, holding, or ended without control",
}
FLYING_STAGES = frozenset({State.TO_START, State.MISSION})
_STAGE = "(its stage)"  # the target "back to the stage the flight is in"

# (from, to) -> why. ``_STAGE`` as target: back to the stage the flight is in.
CONTROL_MOVES: dict[tuple[State, Any], str] = {
    **{(s, State.LINK_LOST): "no autopilot HEARTBEAT for failsafe.heartbeat_timeout_s"
       for s in (State.CONNECT, State.PREPARE, State.TO_START, State.MISSION, State.RESUMING, State.ENDING)},
    (State.LINK_LOST, _STAGE): "HEARTBEAT back, still armed in OFFBOARD/GUIDED (or not flying yet, or any more)",
    (State.LINK_LOST, State.RESUMING): "HEARTBEAT back, the vehicle in the autopilot's setpoint-loss fallback",
    (State.LINK_LOST, State.PASSIVE): "HEARTBEAT back: disarmed, another mode, or resume_after_link_loss off",
    (State.TO_START, State.RESUMING): "left OFFBOARD for the fallback after a link gap or a pause of our stream",
    (State.MISSION, State.RESUMING): "left OFFBOARD for the fallback after a link gap or a pause of our stream",
    (State.PREPARE, State.PASSIVE): "taken over during the takeoff (another mode, or disarmed)",
    (State.TO_START, State.PASSIVE): "pilot takeover (mode change or disarm), or a mode we may not undo",
    (State.MISSION, State.PASSIVE): "pilot takeover (mode change or disarm), or a mode we may not undo",
    (State.RESUMING, _STAGE): "OFFBOARD/GUIDED re-entered, confirmed by HEARTBEAT",
    (State.RESUMING, State.PASSIVE): "re-entering refused, unanswered or never confirmed; or disarmed",
}
BACK_TO_STAGE = _STAGE

STREAMING = frozenset({State.PREPARE, State.TO_START, State.MISSION, State.RESUMING})
SENDING_DECISIONS = frozenset({State.MISSION, State.RESUMING})  # RESUMING: PX4 wants the stream first
IN_CONTROL = frozenset({State.TO_START, State.MISSION})  # in OFFBOARD/GUIDED, confirmed by HEARTBEAT


class TransitionError(RuntimeError):
    """A move the table does not list: a bug in the companion, never a vehicle's doing."""


@dataclass
class Resume:
    """The attempt to re-enter OFFBOARD/GUIDED after a link loss (exists only in RESUMING)."""

    since_v: float | None = None  # vehicle time of the HEARTBEAT from which the link has been up again
    pending: Any = None  # the DO_SET_MODE awaiting its ACK (companion.commands.Pending)
    acked_v: float | None = None  # vehicle time of its ACK


class ControlState:
    """The companion's state and stage. ``log(kind, **detail)`` receives every transition."""

    def __init__(self, log: Callable[..., None] | None = None):
        self._log = log or (lambda kind, **detail: None)
        self._state = State.CONNECT
        self._stage = State.CONNECT
        self._resume: Resume | None = None
        self._passive_cause: str | None = None

    # ------------------------------------------------------------------ what it is

    @property
    def state(self) -> State:
        return self._state

    @property
    def stage(self) -> State:
        return self._stage

    @property
    def resume(self) -> Resume | None:
        return self._resume

    @property
    def passive(self) -> bool:
        return self._state is State.PASSIVE

    @property
    def passive_cause(self) -> str | None:
        """``pilot_override`` or ``failsafe_passive``, once PASSIVE."""
        return self._passive_cause

    @property
    def taken_over(self) -> bool:
        return self._passive_cause == "pilot_override"

    @property
    def in_control(self) -> bool:
        return self._state in IN_CONTROL

    @property
    def streams(self) -> bool:
        return self._state in STREAMING

    @property
    def sends_decisions(self) -> bool:
        return self._state in SENDING_DECISIONS

    @property
    def may_command(self) -> bool:
        return self._state not in (State.LINK_LOST, State.PASSIVE, State.DONE)

    @property
    def flying(self) -> bool:
        """In the air under our command (from OFFBOARD/GUIDED on until the end), whatever the link does."""
        return self._stage in FLYING_STAGES and self._state is not State.PASSIVE

    # ------------------------------------------------------------------ the transitions

    def go(self, to: State | str, reason: str | None = None, *, resume: Resume | None = None,
           cause: str | None = None) -> None:
        """The one transition function, logged with ``reason``.

        ``to`` a stage (:data:`STAGES`): the flight moves on to it (the next one; see
        :meth:`_advance`). Otherwise a control move of :data:`CONTROL_MOVES`, ``BACK_TO_STAGE``
        meaning back to the stage. ``resume`` comes with a move into RESUMING, ``cause`` with one
        into PASSIVE."""
        if to in STAGES:
            self._advance(to, reason)
            return
        if reason is None:
            raise TransitionError(f"a move to {getattr(to, 'name', to)} needs its reason")
        frm = self._state
        if frm is State.PASSIVE:
            raise TransitionError(f"PASSIVE is for ever: refused {getattr(to, 'name', to)} ({reason})")
        if (frm, to) not in CONTROL_MOVES:
            raise TransitionError(f"no move {frm.name} -> {getattr(to, 'name', to)} ({reason})")
        if to is State.RESUMING and self._stage not in FLYING_STAGES:
            raise TransitionError(f"RESUMING only while flying, not in stage {self._stage.name}")
        if (to is State.RESUMING) != (resume is not None):
            raise TransitionError("a resume comes with a move into RESUMING, and only with one")
        target = self._stage if to is _STAGE else to
        self._state = target
        self._resume = resume
        if target is State.PASSIVE:
            self._passive_cause = cause or "failsafe_passive"
        self._log("control_state", **{"from": frm.name, "to": target.name, "reason": reason})

    def _advance(self, stage: State, reason: str | None) -> None:
        """The flight moves on to the next stage, ``stage``. A state that was the old stage follows;
        LINK_LOST and PASSIVE stay (LINK_LOST returns to the new stage later); RESUMING stays while
        flying and gives way to ENDING (the resume is dropped)."""
        if STAGES.index(stage) != STAGES.index(self._stage) + 1:
            raise TransitionError(f"the flight cannot go from stage {self._stage.name} to {stage.name}")
        frm, old_stage = self._state, self._stage
        self._stage = stage
        if frm is old_stage or (frm is State.RESUMING and stage not in FLYING_STAGES):
            self._state = stage
            self._resume = None
        detail = {"from": frm.name, "to": self._state.name, "reason": reason or STAGE_REASONS[stage]}
        if self._state is not stage:
            detail["stage"] = stage.name
        self._log("control_state", **detail)


def transition_table() -> list[tuple[str, str, str]]:
    """(from, to, why) for every move, as docs/companion.md lists them."""
    rows = [(a.name, b.name, STAGE_REASONS[b]) for a, b in itertools.pairwise(STAGES)]
    rows += [(a.name, "the stage" if b is _STAGE else b.name, why) for (a, b), why in CONTROL_MOVES.items()]
    return rows
