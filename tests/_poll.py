"""Waiting for something another thread or process does: poll, never a fixed sleep."""

import time


def poll(cond, timeout_s: float = 2.0):
    """``cond()``'s first truthy value, or its last value after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = cond()
        if value:
            return value
        time.sleep(0.002)
    return cond()
