"""The companion's failsafe table: what a pilot does when its link or its control of the vehicle
changes. One row per condition, as PX4's failsafe framework names its conditions and actions in one
place. :meth:`companion.pilot.Pilot.react` carries a row out; docs/companion.md ("Failsafe table")
shows the same rows, and tests/test_failsafe_table.py checks that the two agree.

How the companion tells PX4's own setpoint-loss fallback from a pilot: PX4 reports a failsafe it
takes. Its commander sends a STATUSTEXT of severity CRITICAL, "Failsafe activated" (or "Failsafe
activated: entering Hold for N seconds"), when the failsafe engages
(src/modules/commander/failsafe/framework.cpp, ``notifyUser``), and its HEARTBEAT's
``system_status`` is MAV_STATE_CRITICAL while armed with ``vehicle_status.failsafe`` set
(src/modules/mavlink/streams/HEARTBEAT.hpp). A pilot's mode switch is a user takeover: no failsafe
text, and the failsafe flag clears. So a switch into the fallback mode counts as PX4's fallback only
with that report; where nothing tells the two apart, the companion stays passive.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass


class Reaction(enum.Enum):
    STOP_COMMANDING = "LINK_LOST: stop streaming and commanding"
    BACK_TO_STAGE = "back to the flight's stage"
    RESUME = "RESUMING: stream, then re-enter OFFBOARD/GUIDED once the link is stable"
    PASSIVE = "PASSIVE: never command again"
    PILOT_OVERRIDE = "PASSIVE (pilot override): never command again"


class Condition(enum.Enum):
    HEARTBEAT_LOST = "heartbeat_lost"
    LINK_BACK_NOT_FLYING = "link_back_not_flying"
    LINK_BACK_IN_CONTROL = "link_back_in_control"
    LINK_BACK_DISARMED = "link_back_disarmed"
    FALLBACK_REPORTED = "fallback_reported"
    FALLBACK_REPORTED_NO_RESUME = "fallback_reported_no_resume"
    OTHER_MODE_AFTER_LOSS = "other_mode_after_loss"
    MODE_CHANGED = "mode_changed"
    DISARMED = "disarmed"
    TAKEN_OVER_IN_TAKEOFF = "taken_over_in_takeoff"
    REENTERED = "reentered"
    REENTRY_FAILED = "reentry_failed"


@dataclass(frozen=True)
class Row:
    when: str  # the condition, as the docs say it
    reaction: Reaction
    event: str  # the flight log's event for it


FAILSAFE_TABLE: dict[Condition, Row] = {
    Condition.HEARTBEAT_LOST: Row(
        "no autopilot HEARTBEAT for `failsafe.heartbeat_timeout_s` of vehicle time (free-running: no message at all "
        "for as long in wall time), in any stage and any wait", Reaction.STOP_COMMANDING, "failsafe_heartbeat_lost"),
    Condition.LINK_BACK_NOT_FLYING: Row(
        "HEARTBEAT back before OFFBOARD/GUIDED was entered, or after the end", Reaction.BACK_TO_STAGE,
        "heartbeat_regained"),
    Condition.LINK_BACK_IN_CONTROL: Row(
        "HEARTBEAT back, still armed in OFFBOARD/GUIDED", Reaction.BACK_TO_STAGE, "failsafe_cleared"),
    Condition.LINK_BACK_DISARMED: Row(
        "HEARTBEAT back, disarmed", Reaction.PASSIVE, "failsafe_passive"),
    Condition.FALLBACK_REPORTED: Row(
        "after a link gap or a pause of our setpoint stream (or within 2 HEARTBEATs after it resumes): the vehicle in "
        "PX4's setpoint-loss fallback mode (Position, Altitude, Hold) and PX4 reports a failsafe (HEARTBEAT "
        "`system_status` CRITICAL or a \"Failsafe activated\" STATUSTEXT since the gap began); "
        "`failsafe.resume_after_link_loss` true", Reaction.RESUME, "failsafe_resume_wait"),
    Condition.FALLBACK_REPORTED_NO_RESUME: Row(
        "as above, with `failsafe.resume_after_link_loss` false", Reaction.PASSIVE, "failsafe_passive"),
    Condition.OTHER_MODE_AFTER_LOSS: Row(
        "after a link gap: any other mode (RTL, Land, a mode a pilot chose, ArduCopter leaving GUIDED)",
        Reaction.PASSIVE, "failsafe_passive"),
    Condition.MODE_CHANGED: Row(
        "the vehicle leaves OFFBOARD/GUIDED while in control, and no failsafe is reported (a pilot or a ground "
        "station; also into the fallback mode during a stream pause)", Reaction.PILOT_OVERRIDE, "pilot_override"),
    Condition.DISARMED: Row(
        "disarmed while flying", Reaction.PILOT_OVERRIDE, "pilot_override"),
    Condition.TAKEN_OVER_IN_TAKEOFF: Row(
        "after our takeoff, a mode other than the takeoff's or ours, or disarmed", Reaction.PILOT_OVERRIDE,
        "pilot_override"),
    Condition.REENTERED: Row(
        "RESUMING: OFFBOARD/GUIDED re-entered, confirmed by HEARTBEAT", Reaction.BACK_TO_STAGE, "failsafe_cleared"),
    Condition.REENTRY_FAILED: Row(
        "RESUMING: the mode change refused, unanswered, or not shown by HEARTBEAT within 5 s", Reaction.PASSIVE,
        "failsafe_passive"),
}


def markdown_rows() -> list[str]:
    """The table as docs/companion.md shows it, one line per row."""
    return [f"| {row.when} | {row.reaction.value} | `{row.event}` |" for row in FAILSAFE_TABLE.values()]
