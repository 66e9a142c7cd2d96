"""The driver interface every backend implements, and the registry that picks one by name.

Lifetime is a context manager: ``with open_driver(cfg) as drv: drv.enable(); ...``. Leaving
the block disables the motors whatever happened inside it. Faults come back as data in
``MotorState.fault``; a backend that cannot talk to its hardware raises ``DriverError``
within a bounded time and never blocks the loop indefinitely.
"""

from __future__ import annotations

import abc
from collections.abc import Callable
from typing import Any

from endolock.errors import ConfigError
from endolock.types import MotorSetpoints, MotorState


class Driver(abc.ABC):
    """One set of motors. Positions are radians at the motor shaft."""

    #: the name this backend is registered under
    backend: str = ""

    def __init__(self, n_motors: int) -> None:
        if n_motors < 1:
            raise ConfigError(f"drivers: n_motors = {n_motors}: expected at least 1")
        self.n_motors = n_motors
        self._open = False

    # -- lifetime -------------------------------------------------------------------
    def open(self) -> None:
        """Connect to the hardware. Idempotent."""
        self._open = True

    def close(self) -> None:
        """Disable the motors (best effort) and release the link. Idempotent."""
        if self._open:
            try:
                self.disable()
            finally:
                self._open = False

    def __enter__(self) -> Driver:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- commands -------------------------------------------------------------------
    @abc.abstractmethod
    def enable(self) -> None:
        """Power the motors, holding their present positions."""

    @abc.abstractmethod
    def disable(self) -> None:
        """Remove torque. Must not raise for a link that is already gone."""

    @abc.abstractmethod
    def write(self, setpoints: MotorSetpoints) -> None:
        """Send goal positions (one per motor)."""

    @abc.abstractmethod
    def read(self) -> MotorState:
        """Present positions and velocities; faults as data."""

    def hold(self) -> None:
        """Safe state that keeps the scope where it is: goal := present position.

        The default reads and writes back; backends with a native quick-stop override it.
        Falls back to ``disable`` when the read itself fails.
        """
        try:
            state = self.read()
            if state.ok:
                self.write(MotorSetpoints(positions_rad=state.positions_rad, t_ns=state.t_ns))
                return
        except Exception:  # noqa: BLE001 - the safe state must be reached whatever failed
            pass
        self.disable()

    def _check_setpoints(self, setpoints: MotorSetpoints) -> None:
        if len(setpoints.positions_rad) != self.n_motors:
            raise ValueError(
                f"{self.backend}: {len(setpoints.positions_rad)} setpoints for {self.n_motors} motors"
            )


_BACKENDS: dict[str, Callable[..., Driver]] = {}


def register_backend(name: str, factory: Callable[..., Driver]) -> None:
    _BACKENDS[name] = factory


def available_backends() -> list[str]:
    _load_builtin_backends()
    return sorted(_BACKENDS)


def open_driver(name: str, **options: Any) -> Driver:
    """Build (not yet open) the backend registered as ``name``."""
    _load_builtin_backends()
    try:
        factory = _BACKENDS[name]
    except KeyError:
        raise ConfigError(
            f"drivers.backend = {name!r}: expected one of {', '.join(sorted(_BACKENDS))}"
        ) from None
    return factory(**options)


def _load_builtin_backends() -> None:
    # Imported lazily so that a missing optional library only matters to its own backend.
    import importlib

    for module in ("endolock.drivers.sim", "endolock.drivers.dynamixel", "endolock.drivers.cia402"):
        try:
            importlib.import_module(module)
        except ModuleNotFoundError as exc:
            if exc.name != module:  # the module exists but one of its imports does not
                raise
