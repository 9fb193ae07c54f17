"""What the companion's links dropped, by kind, so that each count says what it counts.

Two kinds, never mixed:

* **malformed**: frames the parser rejected (``BAD_DATA``: truncated, bad CRC, bad or missing
  signature when signing is on) and parser exceptions. Something is wrong on the link.
* **unknown**: well-formed frames of message ids the companion's dialect (ardupilotmega) does not
  define. PX4 speaks the development dialect, so a PX4 link always has some; pymavlink cannot
  CRC-check an unknown id, so random bytes may count here too. Ignored, not an error.

One event per kind when its count first leaves zero; the totals are in the summary's ``links``.
"""

from __future__ import annotations

MALFORMED_EVENT = "bad_frames"
UNKNOWN_EVENT = "unknown_messages"
EVENT_DETAIL = {
    MALFORMED_EVENT: "malformed or unsigned MAVLink frames dropped (counted in the summary's links)",
    UNKNOWN_EVENT: ("frames of message ids outside the ardupilotmega dialect ignored, e.g. PX4's "
                    "development dialect (counted in the summary's links)"),
}


def malformed(link) -> int:
    c = link.counters
    return c.bad_frames + c.parser_errors


def unknown(link) -> int:
    return link.counters.unknown_frames


class InputCounters:
    """Totals over the links; ``update`` returns the events due (a kind seen for the first time)."""

    def __init__(self) -> None:
        self.malformed = 0
        self.unknown = 0

    def update(self, *links) -> list[tuple[str, str]]:
        live = [x for x in links if x is not None]
        m, u = sum(malformed(x) for x in live), sum(unknown(x) for x in live)
        due = []
        if m and not self.malformed:
            due.append((MALFORMED_EVENT, EVENT_DETAIL[MALFORMED_EVENT]))
        if u and not self.unknown:
            due.append((UNKNOWN_EVENT, EVENT_DETAIL[UNKNOWN_EVENT]))
        self.malformed, self.unknown = m, u
        return due
