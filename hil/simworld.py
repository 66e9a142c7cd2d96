"""The simulated world as the simulated drives see it: one lock shared by every thread.

A simulated drive answers its link in a thread of its own while the loop thread renders
camera frames from the same world, so both must take the world's lock. ``world_lock``
hands out one re-entrant lock per world object; ``LockedWorld`` wraps the three calls the
drives make. The lead's loop takes ``world_lock(scope)`` around its own world accesses.
"""

from __future__ import annotations

import threading
import weakref

from endolock.clock import MonotonicClock

_LOCKS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
_GUARD = threading.Lock()


def world_lock(world: object) -> threading.RLock:
    with _GUARD:
        lock = _LOCKS.get(world)
        if lock is None:
            lock = threading.RLock()
            _LOCKS[world] = lock
        return lock


class LockedWorld:
    """``SimulatedMotors`` calls made under the world's lock, stamped by the world's clock.

    The world's clock (the virtual endoscope's, possibly simulated and far faster than real
    time) stamps every command, so motion never depends on the simulator's wall clock.
    """

    def __init__(self, world) -> None:
        self.world = world
        self.n_motors = world.n_motors
        self.lock = world_lock(world)
        self.clock = getattr(world, "clock", None) or MonotonicClock()

    def command(self, positions_rad: tuple[float, ...]) -> None:
        with self.lock:
            self.world.command(tuple(positions_rad), self.clock.now_ns())

    def motor_state(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        with self.lock:
            return self.world.motor_state(self.clock.now_ns())

    def set_torque(self, enabled: bool) -> None:
        with self.lock:
            self.world.set_torque(enabled, self.clock.now_ns())
