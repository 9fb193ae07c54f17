"""Waiting in a test for something to happen: poll the condition until it holds, with a deadline,
and fail naming what was waited for (never a sleep that hopes the event came meanwhile)."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TypeVar

T = TypeVar("T")

POLL_S = 0.01  # wall seconds between two looks: often enough for a test, rare enough not to spin


class WaitTimeout(AssertionError):
    """What a test waited for did not happen in time."""


def wait_until(cond: Callable[[], T], timeout_s: float, what: str, poll_s: float = POLL_S) -> T:
    """``cond()``'s first truthy value, looked at every ``poll_s`` wall seconds; WaitTimeout naming
    ``what`` if it is still falsy after ``timeout_s`` wall seconds. ``cond`` may block for a while
    itself (a receive with a timeout): then it paces the loop and ``poll_s`` can be 0."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = cond()
        if value:
            return value
        left = deadline - time.monotonic()
        if left <= 0:
            raise WaitTimeout(f"waited {timeout_s:g} s (wall) for {what}; it did not happen")
        if poll_s > 0:
            time.sleep(min(poll_s, left))  # the poll interval: the one sleep that waits, with a deadline
