"""One clock interface, two clocks: the real monotonic one and a simulated one.

The loop sleeps *until an absolute deadline*, never for a period, so jitter does not
accumulate. On the simulated clock ``sleep_until`` just moves time forward, which lets the
HIL harness run the very same loop in lock-step and far faster than real time.
"""

from __future__ import annotations

import time
from typing import Protocol


class Clock(Protocol):
    def now_ns(self) -> int: ...

    def sleep_until(self, t_ns: int) -> None: ...

    @property
    def simulated(self) -> bool: ...


class MonotonicClock:
    """``time.monotonic_ns`` with a sleep that wakes a little early and then spins."""

    simulated = False

    #: the last stretch before a deadline is spun rather than slept: OS sleeps overshoot
    spin_ns: int = 200_000

    def now_ns(self) -> int:
        return time.monotonic_ns()

    def sleep_until(self, t_ns: int) -> None:
        while True:
            remaining = t_ns - time.monotonic_ns()
            if remaining <= 0:
                return
            if remaining > self.spin_ns:
                time.sleep((remaining - self.spin_ns) / 1e9)


class SimClock:
    """A clock that only moves when told to. Starts at ``start_ns`` (default 0)."""

    simulated = True

    def __init__(self, start_ns: int = 0) -> None:
        self._t = int(start_ns)

    def now_ns(self) -> int:
        return self._t

    def sleep_until(self, t_ns: int) -> None:
        if t_ns > self._t:
            self._t = int(t_ns)

    def advance(self, dt_ns: int) -> None:
        """Let simulated time pass, as a stage that takes ``dt_ns`` to compute would."""
        if dt_ns < 0:
            raise ValueError("time does not run backwards")
        self._t += int(dt_ns)
