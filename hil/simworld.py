"""The simulated world as the simulated drives see it: one lock shared by every thread.

A simulated drive answers its link in a thread of its own while the loop thread renders
camera frames from the same world, so both must take the world's lock. ``world_lock``
hands out one re-entrant lock per world object; ``LockedWorld`` wraps the three calls the
drives make. The lead's loop takes ``world_lock(scope)`` around its own world accesses.
"""

from __future__ import annotations

import math
import random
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


class SimulatedBus:
    """What every simulated drive bus shares: the motors in bus order and their encoder
    units, the optional world the drives move (under its lock), the injected faults with
    their own seeded randomness, and a start/stop lifetime.

    Subclasses implement ``start`` / ``stop`` and call ``_world_torque_to(on)`` when the
    drives' power changes and ``_world_goals(counts)`` when new goals arrive.
    """

    what = "drives"

    def __init__(self, ids, world, counts_per_rev: int, faults, tick_s: float) -> None:
        self.order = list(ids)
        self.cpr = counts_per_rev
        self.world = LockedWorld(world) if world is not None else None
        if self.world is not None and self.world.n_motors != len(self.order):
            raise ValueError(f"{self.what}: world has {self.world.n_motors} motors, {len(self.order)} IDs given")
        self.faults = faults
        self.rng = random.Random(faults.seed)
        self.tick_s = tick_s
        self._world_torque = False
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def _serve_in_thread(self, target, name: str) -> None:
        self._thread = threading.Thread(target=target, name=name, daemon=True)
        self._thread.start()

    def _stop_serving(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def _world_torque_to(self, on: bool) -> bool:
        """Power the world's motors on or off; True when that changed anything."""
        if self.world is None or on == self._world_torque:
            return False
        self._world_torque = on
        self.world.set_torque(on)
        return True

    def _world_goals(self, counts) -> None:
        """Forward goal positions (encoder counts, bus order) to a powered world."""
        if self.world is not None and self._world_torque:
            k = 2 * math.pi / self.cpr
            self.world.command(tuple(c * k for c in counts))


def trapezoid_step(pos: float, vel: float, goal: float, vmax: float, amax: float,
                   dt: float) -> tuple[float, float]:
    """One step of a drive's own motion towards ``goal``: at most ``vmax``, accelerating at
    most ``amax`` (inf = no limit), never faster than it can still brake to a stop at the
    goal; lands exactly on the goal instead of overshooting it. Returns (pos, vel)."""
    err = goal - pos
    want = math.copysign(min(vmax, math.sqrt(2 * amax * abs(err)) if amax < math.inf else vmax), err)
    dv = want - vel
    if amax < math.inf:
        dv = max(-amax * dt, min(amax * dt, dv))
    vel += dv
    step = vel * dt
    if abs(step) >= abs(err):
        return goal, 0.0
    return pos + step, vel
