"""Link faults applied between the vehicle and its ports: loss, latency, duplication, reordering,
garbage bytes and blackouts, all on frames (outgoing: each packed frame per link; incoming: each
parsed message), all timed in vehicle seconds, all drawn from one seeded numpy Generator.

Delayed frames wait in a heap until their vehicle release time; the server drains it every loop.
"""

from __future__ import annotations

import heapq
import itertools
from dataclasses import dataclass, field

import numpy as np

from sim.standins.faults import MAX_GARBAGE_BYTES, REORDER_HOLD_S, FaultSpec


@dataclass
class FaultCounters:
    dropped_out: int = 0
    dropped_in: int = 0
    blackout_out: int = 0
    blackout_in: int = 0
    duplicated: int = 0
    reordered: int = 0
    garbage_frames: int = 0
    delayed: int = 0

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


@dataclass(order=True)
class _Held:
    due_s: float
    seq: int
    direction: str = field(compare=False)   # "out" | "in"
    link_index: int = field(compare=False)
    item: object = field(compare=False)     # bytes (out) or a MAVLink message (in)


class LinkFaults:
    def __init__(self, spec: FaultSpec, rng: np.random.Generator, events):
        self.spec = spec
        self.rng = rng
        self.events = events
        self.counters = FaultCounters()
        self._heap: list[_Held] = []
        self._seq = itertools.count()
        self._latency_s = spec.latency_ms / 1000.0
        self._in_blackout = False

    def update(self, now_s: float) -> None:
        """Log blackout starts/ends as they happen."""
        b = self.spec.in_blackout(now_s)
        if b != self._in_blackout:
            self._in_blackout = b
            self.events("fault_blackout_start" if b else "fault_blackout_end", now_s)

    def _schedule(self, direction: str, link_index: int, item, now_s: float) -> list:
        """Apply loss/dup/reorder/latency to one frame; returns frames to pass on at once."""
        s, r = self.spec, self.rng
        if s.in_blackout(now_s):
            if direction == "out":
                self.counters.blackout_out += 1
            else:
                self.counters.blackout_in += 1
            return []
        if s.loss and r.random() < s.loss:
            if direction == "out":
                self.counters.dropped_out += 1
            else:
                self.counters.dropped_in += 1
            return []
        copies = 2 if s.dup and r.random() < s.dup else 1
        if copies == 2:
            self.counters.duplicated += 1
        now_out = []
        for _ in range(copies):
            delay = self._latency_s
            if s.reorder and r.random() < s.reorder:
                delay += REORDER_HOLD_S
                self.counters.reordered += 1
            if delay > 0:
                self.counters.delayed += 1
                heapq.heappush(self._heap, _Held(now_s + delay, next(self._seq), direction, link_index, item))
            else:
                now_out.append(item)
        return now_out

    def outgoing(self, link_index: int, frame: bytes, now_s: float) -> list[bytes]:
        s = self.spec
        if s.garbage and not s.in_blackout(now_s) and self.rng.random() < s.garbage:
            n = int(self.rng.integers(1, MAX_GARBAGE_BYTES + 1))
            frame = self.rng.bytes(n) + frame
            self.counters.garbage_frames += 1
        return self._schedule("out", link_index, frame, now_s)

    def incoming(self, link_index: int, msg, now_s: float) -> list:
        return self._schedule("in", link_index, msg, now_s)

    def due(self, now_s: float) -> list[_Held]:
        """Held frames whose release time has come (a blackout still drops them)."""
        out = []
        while self._heap and self._heap[0].due_s <= now_s:
            h = heapq.heappop(self._heap)
            if self.spec.in_blackout(h.due_s):
                if h.direction == "out":
                    self.counters.blackout_out += 1
                else:
                    self.counters.blackout_in += 1
                continue
            out.append(h)
        return out

    def next_due_s(self) -> float | None:
        return self._heap[0].due_s if self._heap else None
