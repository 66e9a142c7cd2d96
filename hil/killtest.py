"""Kill the service mid-motion and time how fast the simulated drives stop by themselves.

The simulator runs in this process; the "service" is a child process with the real backend
talking over a real link (pty, or the Unix-socket CAN bus). It drives the motors towards a
far goal they would keep moving to; once they move it is SIGKILLed, and the simulator side
records when each drive stopped: the Dynamixel bus watchdog (address 98) tripping, or the
CiA 402 heartbeat consumer (0x1016) faulting the drive. Used by the SIGKILL test and by
the benchmark. The service uses a 40 ms bus watchdog / 50 ms heartbeat consumer: the rest
of the 100 ms budget is left for the simulator's own scheduling on a busy host.
"""

from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

_PRELUDE = """
import sys, time
from endolock.types import MotorSetpoints
"""

_LOOP = """
from endolock.types import DriveFault
d.open(); d.enable()
k = 0
while True:
    d.write(MotorSetpoints((100.0,) * 4))  # far away: the motors keep moving towards it
    if d.read().fault is DriveFault.WATCHDOG:  # this process was starved on a busy host
        d.fault_reset(); d.enable()
    k += 1
    if k == 10:
        print("moving", flush=True)
    time.sleep(0.005)
"""

SERVICES = {
    "dynamixel": _PRELUDE + textwrap.dedent("""
        from endolock.drivers.dynamixel import DynamixelDriver
        d = DynamixelDriver(4, port=sys.argv[1], ids=(1, 2, 3, 4), watchdog_ms=40, profile_velocity_rad_s=2.0)
    """) + _LOOP,
    "cia402": _PRELUDE + textwrap.dedent("""
        from endolock.drivers.cia402 import Cia402Driver
        d = Cia402Driver(4, interface="uds", channel=sys.argv[1], mode="pp", heartbeat_ms=10, consumer_ms=50,
                         profile_velocity_rad_s=2.0, profile_acceleration_rad_s2=50.0)
    """) + _LOOP,
}


def poll(cond, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.001)
    return bool(cond())


def _spawn(kind: str, link: str) -> subprocess.Popen:
    # -P: never put the working directory first on sys.path, where a source checkout
    # would shadow the installed package (endolock.drivers lives in drivers/ there)
    proc = subprocess.Popen([sys.executable, "-P", "-c", SERVICES[kind], link],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    ready, _, _ = select.select([proc.stdout], [], [], 15.0)
    line = proc.stdout.readline() if ready else b""
    if line.strip() != b"moving":
        proc.kill()
        err = proc.stderr.read()[-2000:].decode(errors="replace")
        raise RuntimeError(f"{kind} service did not start: {line!r} {err}")
    return proc


def _kill(proc: subprocess.Popen) -> float:
    os.kill(proc.pid, signal.SIGKILL)
    t_kill = time.monotonic()
    proc.wait(timeout=5)
    return t_kill


def sigkill_stop(kind: str) -> dict:
    """{"moving": bool, "stop_s": [per drive], "snapshots": [...], "still": bool}."""
    ids = (1, 2, 3, 4)
    if kind == "dynamixel":
        from endolock.hil.dxl_sim import DxlBusSim

        with DxlBusSim(ids) as sim:
            proc = _spawn(kind, sim.port)
            try:
                moving = poll(lambda: all(sim.snapshot(i)["vel"] > 0 and not sim.snapshot(i)["tripped_at"]
                                          for i in ids), 5.0)
            finally:
                t_kill = _kill(proc)
            stopped = poll(lambda: all(sim.snapshot(i)["tripped_at"] for i in ids), 1.0)
            return _result(sim, ids, moving, stopped, t_kill, "tripped_at")
    if kind == "cia402":
        from endolock.drivers.cia402_states import State
        from endolock.hil.can_uds import UdsHub
        from endolock.hil.cia402_sim import Cia402BusSim

        with tempfile.TemporaryDirectory() as tmp:
            path = str(Path(tmp) / "can.sock")
            with UdsHub(path), Cia402BusSim(ids, interface="uds", channel=path) as sim:
                proc = _spawn(kind, path)
                try:
                    moving = poll(lambda: all(sim.snapshot(i)["vel"] > 0 and sim.snapshot(i)["fault_at"] is None
                                              for i in ids), 5.0)
                finally:
                    t_kill = _kill(proc)
                stopped = poll(lambda: all(sim.snapshot(i)["state"] is State.FAULT for i in ids), 1.0)
                return _result(sim, ids, moving, stopped, t_kill, "fault_at")
    raise ValueError(f"kind {kind!r}: expected dynamixel or cia402")


def _result(sim, ids, moving: bool, stopped: bool, t_kill: float, key: str) -> dict:
    snaps = [sim.snapshot(i) for i in ids]
    stop_s = [(s[key] - t_kill) if s[key] else float("inf") for s in snaps]
    p0 = sim.snapshot(ids[0])["pos"]
    still = poll(lambda: sim.snapshot(ids[0])["pos"] != p0, 0.03) is False
    return {"moving": moving, "stopped": stopped, "stop_s": stop_s, "snapshots": snaps, "still": still}
