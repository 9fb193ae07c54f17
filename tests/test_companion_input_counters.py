"""Frame counters say what they count: an unknown message id (PX4's development dialect) is not a
malformed frame (companion/input_counters.py, companion/link.py)."""

from __future__ import annotations

from companion.input_counters import MALFORMED_EVENT, UNKNOWN_EVENT, InputCounters
from companion.link import Link
from companion.mavlink import mavlink


class _Conn:
    """A connection that hands out pre-parsed messages (Link's non-raw path)."""

    def __init__(self, msgs):
        self.msgs = list(msgs)

    def recv_msg(self):
        return self.msgs.pop(0) if self.msgs else None


def _parse(frame: bytes) -> list:
    p = mavlink.MAVLink(None)
    p.robust_parsing = True
    return p.parse_buffer(frame) or []


def _frame_with_msgid(msgid: int) -> bytes:
    """A MAVLink 2 HEARTBEAT frame relabelled as message ``msgid`` (its CRC then does not match,
    which pymavlink cannot check for an id it does not know)."""
    enc = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    buf = bytearray(mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3).pack(enc, force_mavlink1=False))
    buf[7:10] = msgid.to_bytes(3, "little")
    return bytes(buf)


def test_unknown_dialect_frame_counts_as_unknown_not_malformed():
    dev_only_id = 0xFFF0  # not in ardupilotmega (PX4's dev dialect adds ids like this)
    assert dev_only_id not in mavlink.mavlink_map
    unknown = _parse(_frame_with_msgid(dev_only_id))
    assert unknown and unknown[0].get_type().startswith("UNKNOWN")
    link = Link(_Conn(unknown), "autopilot", "test:")
    assert link.poll() == []
    assert link.counters.unknown_frames == 1 and link.counters.bad_frames == 0
    counts = InputCounters()
    events = counts.update(link)
    assert [k for k, _ in events] == [UNKNOWN_EVENT]
    assert "dialect" in events[0][1] and "malformed" not in events[0][1]
    assert counts.malformed == 0 and counts.unknown == 1
    assert counts.update(link) == []  # once per kind


def test_malformed_frame_counts_as_malformed():
    good = mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3).pack(mavlink.MAVLink(None, 1, 1))
    bad = bytearray(good)
    bad[-1] ^= 0xFF  # CRC broken on a known id
    msgs = _parse(bytes(bad))
    assert msgs and msgs[0].get_type() == "BAD_DATA"
    link = Link(_Conn(msgs), "autopilot", "test:")
    link.poll()
    counts = InputCounters()
    assert [k for k, _ in counts.update(link, None)] == [MALFORMED_EVENT]
    assert counts.malformed == 1 and counts.unknown == 0
