"""Lockstep over MAVLink TIMESYNC: vehicle time advances only when every participant has handled
the previous tick (as PX4 and Gazebo run in lockstep).

The simulated vehicle (the tick's master) sends a tick's telemetry, then a TIMESYNC *request*
(``tc1 = 0``, ``ts1`` = the tick's vehicle time in ns) to one participant at a time; a participant
answers it (``tc1`` = its own time, non-zero; ``ts1`` copied: MAVLink's TIMESYNC reply) once it
has handled everything up to the request, and only then does the vehicle ask the next one, or
advance. ``ts1 = HELLO_NS`` is asked before the first tick, so nothing is sent before every
participant listens; a participant that is done answers ``ts1 = BYE_NS`` once and is no longer
asked (one that falls silent for PEER_SILENT_WALL_S, a crash, is dropped too).

An answer's ``tc1`` is the participant's time: the tick's own, or, for a participant that has
nothing to say before a later tick (the rUAV emulator reports at whole vehicle seconds), that
tick's time (``tc1 > ts1``). The vehicle then does not wait for it before that tick: it still gets
every tick's telemetry (in order, in one datagram with the next request), but a tick costs one
round trip fewer. A participant that reacts every tick (the companion) answers the tick's time.

A participant follows one rule, which fixes the order in which it sees its links (and so makes a
run deterministic, byte for byte, at any machine load): it handles the vehicle link's messages as
they come, and reads its other links only when the vehicle's request arrives, then does its
periodic work, then answers.

Real autopilots send TIMESYNC requests too (PX4 to its companions, for clock sync): answering them
is ordinary MAVLink behaviour.
"""

from __future__ import annotations

from companion.mavlink import mavlink

HELLO_NS = -1  # ts1 of the request sent before the first tick
BYE_NS = -2  # ts1 of a participant's last answer: it leaves (the vehicle goes on without it)


def is_request(msg) -> bool:
    return msg.get_type() == "TIMESYNC" and msg.tc1 == 0


def is_reply(msg) -> bool:
    return msg.get_type() == "TIMESYNC" and msg.tc1 != 0


def tick_ns(t_s: float) -> int:
    return round(t_s * 1e9)


def request(t_ns: int):
    return mavlink.MAVLink_timesync_message(0, t_ns)


def goodbye():
    return mavlink.MAVLink_timesync_message(1, BYE_NS)


def reply(req, own_ns: int):
    """The answer to ``req``: ``tc1`` our time (never 0, which would read as a request), ``ts1`` copied."""
    return mavlink.MAVLink_timesync_message(max(1, int(own_ns)), req.ts1)
