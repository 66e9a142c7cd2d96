"""Benchmark section "drivers": one write + read cycle of 4 motors over each simulated link,
and how fast the drives stop by themselves when the service is killed.

Methods: ``dynamixel-pty`` (SYNC WRITE + SYNC READ through a real pty to the servo
simulator), ``cia402-virtual`` (RPDOs + SYNC + TPDOs on python-can's virtual bus to
canopen LocalNode drives), ``cia402-uds`` (the same across the Unix-socket CAN bus),
``sim`` (in-process, no link: the floor of the interface itself).

``wire_ms`` is what the same cycle would occupy on the real wire: the bytes of the
Dynamixel packets at 10 bits per byte and 1 Mbaud, or the CAN frames' nominal bits
(47 + 8 per data byte, no stuffing) at 1 Mbit/s. A pty moves bytes at memory speed, so the
measured time is the software's share and ``wire_ms`` the bus's.
``sigkill_stop_ms`` (full run only): a service process is killed mid-motion; the worst
time from the kill to a simulated drive stopping by its own watchdog / heartbeat consumer.
"""

from __future__ import annotations

import math
import os
import time

from endolock.bench._stats import percentiles_ms, time_calls

SECTION = "drivers"
HELP = "motor backends: write+read cycle time over each simulated link (4 motors)"

N_MOTORS = 4


def _cycle_fn(drv, faults: list[int]):
    k = [0]

    def cycle():
        from endolock.types import MotorSetpoints

        k[0] += 1
        g = 0.2 * math.sin(k[0] * 0.01)
        drv.write(MotorSetpoints((g, -g, 0.5 * g, 0.1)))
        if not drv.read().ok:
            faults[0] += 1  # counted and reported: a figure with faults is not a clean one

    return cycle


def _dxl_wire_ms() -> float:
    from endolock.drivers import dxl_protocol as dxl

    ids = list(range(1, N_MOTORS + 1))
    out = len(dxl.sync_write(dxl.ADDR_GOAL_POSITION, 4, {i: b"\0\0\0\0" for i in ids}))
    out += len(dxl.sync_read(ids, dxl.ADDR_PRESENT_VELOCITY, 8))
    back = N_MOTORS * len(dxl.status(1, 0, b"\0" * 8))
    return (out + back) * 10 / 1_000_000 * 1e3


def _can_wire_ms() -> float:
    frame = lambda n: 47 + 8 * n  # noqa: E731 - nominal bits of a standard frame
    bits = N_MOTORS * frame(6) + frame(0) + N_MOTORS * (frame(6) + frame(4))
    return bits / 1_000_000 * 1e3


def _measure(kind: str, repeats: int, **options) -> dict[str, float]:
    from endolock.hil.drives import start_simulated_drives

    with start_simulated_drives(kind, N_MOTORS, **options) as drv:
        drv.enable()
        cpu0 = time.process_time()
        faults = [0]
        samples = time_calls(_cycle_fn(drv, faults), repeats, warmup=20)
        cpu = time.process_time() - cpu0
        stats = drv.stats()
    out = percentiles_ms(samples)
    # CPU of every thread of this process (backend + simulator) per cycle: unlike the
    # wall-clock tail, it does not grow when other processes compete for the cores.
    out["cpu_ms_mean"] = cpu / (repeats + 20) * 1e3
    out["cycle_ms_p99"] = out["ms_p99"]
    out["cycles"] = float(len(samples))
    out["retries"] = float(stats.get("retries", 0))
    out["faulted_cycles"] = float(faults[0])
    return out


def run(args) -> dict[str, dict[str, float]]:
    import tempfile
    from pathlib import Path

    from endolock.hil.can_uds import UdsHub

    repeats = 300 if args.quick else 3000
    # The cycle is timed with lenient watchdogs, so a busy host cannot trip them mid-run;
    # the production watchdogs are what sigkill_stop_ms measures.
    dxl_opts, can_opts = {"watchdog_ms": 500}, {"consumer_ms": 500}
    results = {}
    results["dynamixel-pty"] = {**_measure("dynamixel", repeats, **dxl_opts), "wire_ms": _dxl_wire_ms()}
    results["cia402-virtual"] = {**_measure("cia402", repeats, **can_opts), "wire_ms": _can_wire_ms()}
    with tempfile.TemporaryDirectory() as tmp:
        path = str(Path(tmp) / "can.sock")
        with UdsHub(path):
            results["cia402-uds"] = {**_measure("cia402", repeats, interface="uds", channel=path, **can_opts),
                                     "wire_ms": _can_wire_ms()}
    results["sim"] = _measure("sim", repeats)
    results["sim"]["load_avg_1min"] = os.getloadavg()[0]  # how busy the machine was
    if not args.quick:
        from endolock.hil.killtest import sigkill_stop

        results["dynamixel-pty"]["sigkill_stop_ms"] = max(sigkill_stop("dynamixel")["stop_s"]) * 1e3
        results["cia402-uds"]["sigkill_stop_ms"] = max(sigkill_stop("cia402")["stop_s"]) * 1e3
    return results
