"""Motor driver backends behind one interface (like python-can's BusABC)."""

from endolock.drivers.base import Driver, available_backends, open_driver, register_backend

__all__ = ["Driver", "available_backends", "open_driver", "register_backend"]
