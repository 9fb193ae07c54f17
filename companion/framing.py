"""MAVLink framing below pymavlink's parser: splitting a datagram into frames by their headers,
and resetting a parser. One implementation, for the companion and the stand-ins alike.

Reading a frame's message id from its header lets a receiver skip the high-rate telemetry it never
uses without decoding it (at a high speed-up, decoding costs the CPU the setpoint stream needs);
the frames it does use still go through pymavlink's parser whole (CRC and signature checked).
"""

from __future__ import annotations

from collections.abc import Iterator

from companion.mavlink import mavlink

STX_V2 = 0xFD
STX_V1 = 0xFE
_V2_HEADER_PLUS_CRC = 12  # magic, len, incompat, compat, seq, sysid, compid, msgid (3) + CRC (2)
_V2_SIGNATURE = 13
_V1_HEADER_PLUS_CRC = 8


def split_frames(data: bytes) -> Iterator[tuple[int | None, bytes]]:
    """(msgid, frame) for each whole MAVLink 1/2 frame in a datagram; (None, bytes) for junk or a
    truncated frame (one such item per run of junk)."""
    i, n = 0, len(data)
    while i < n:
        b = data[i]
        if b == STX_V2 and i + 10 <= n:
            total = _V2_HEADER_PLUS_CRC + data[i + 1] + (_V2_SIGNATURE if data[i + 2] & 0x01 else 0)
            if i + total > n:
                yield None, data[i:]
                return
            yield data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16), data[i:i + total]
            i += total
        elif b == STX_V1 and i + 6 <= n:
            total = _V1_HEADER_PLUS_CRC + data[i + 1]
            if i + total > n:
                yield None, data[i:]
                return
            yield data[i + 5], data[i:i + total]
            i += total
        else:
            j = i + 1
            while j < n and data[j] not in (STX_V2, STX_V1):
                j += 1
            yield None, data[i:j]
            i = j


def reset_parser(mav) -> None:
    """Drop whatever a pymavlink parser holds (after a parser exception, or a new TCP client)."""
    mav.buf = bytearray()
    mav.buf_index = 0
    mav.expected_length = mavlink.HEADER_LEN_V1 + 2
