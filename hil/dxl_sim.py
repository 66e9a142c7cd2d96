"""A bus of simulated Dynamixel X-series servos on the far side of a real pseudo-terminal.

``DxlBusSim`` opens a pty pair; the backend opens the slave path with pyserial exactly as it
would open /dev/ttyUSB0. The simulator reads the master side, parses instruction packets
byte by byte with the same codec, answers with status packets and keeps a control table per
servo: operating mode, torque, profile velocity / acceleration, goal and present position,
hardware-error status and the bus watchdog (address 98, 20 ms units: a servo whose torque
is on and that hears nothing for that long stops and sets the register to 0xFF).

Motion is either the servo's own trapezoidal profile (no world) or the world's: goals go to
``world.command`` as soon as they arrive and present positions come from
``world.motor_state``, so the virtual endoscope's plant is what moves.

Faults on demand (``faults``): dropped / corrupted / delayed replies, garbage on the line,
encoder noise, a hardware error, and ``disconnect()`` (the cable pulled).

Run it as a process with ``python -m endolock.hil.dxl_sim --ids 1,2,3,4``: it prints the
slave path and serves until killed.
"""

from __future__ import annotations

import contextlib
import math
import os
import select
import struct
import threading
import time
import tty
from dataclasses import dataclass

from endolock.drivers import dxl_protocol as dxl
from endolock.hil.simworld import SimulatedBus, trapezoid_step

TABLE_SIZE = 256
#: speed of a servo without a profile velocity (XM430-W350 at 12 V, no load: ~46 rev/min)
MAX_SPEED_RPM = 46.0


@dataclass
class DxlFaults:
    """What goes wrong, on demand. Counters fire on the next N replies; rates are random."""

    drop_next: int = 0  # swallow the next N status packets
    corrupt_next: int = 0  # flip a byte in the next N status packets (CRC fails)
    drop_rate: float = 0.0
    corrupt_rate: float = 0.0
    garbage_rate: float = 0.0  # random bytes before a reply
    delay_s: float = 0.0  # every reply this late
    encoder_noise_counts: float = 0.0  # std of the present-position noise
    seed: int = 0


class ServoSim:
    """One servo's control table and its motion."""

    def __init__(self, dxl_id: int, model: int = 1020, counts_per_rev: int = 4096) -> None:
        self.id = dxl_id
        self.model = model
        self.cpr = counts_per_rev
        self.table = bytearray(TABLE_SIZE)
        self.pos = 0.0  # counts
        self.vel = 0.0  # counts / s
        self.last_rx = time.monotonic()
        self.watchdog_tripped_at: float | None = None
        self.reset()

    def reset(self) -> None:
        """Power-on state (also what REBOOT leaves): torque off, errors cleared."""
        t = self.table
        struct.pack_into("<H", t, dxl.ADDR_MODEL_NUMBER, self.model)
        t[dxl.ADDR_FIRMWARE] = 46
        t[dxl.ADDR_ID] = self.id
        t[dxl.ADDR_BAUD_RATE] = 3  # 1 Mbaud
        t[dxl.ADDR_OPERATING_MODE] = dxl.OP_POSITION
        t[dxl.ADDR_STATUS_RETURN_LEVEL] = 2
        t[dxl.ADDR_TORQUE_ENABLE] = 0
        t[dxl.ADDR_HARDWARE_ERROR] = 0
        t[dxl.ADDR_BUS_WATCHDOG] = 0
        self.set_i32(dxl.ADDR_GOAL_POSITION, round(self.pos))
        self.vel = 0.0
        self.watchdog_tripped_at = None

    def i32(self, addr: int) -> int:
        return struct.unpack_from("<i", self.table, addr)[0]

    def set_i32(self, addr: int, value: int) -> None:
        struct.pack_into("<i", self.table, addr, int(max(-(2**31), min(2**31 - 1, value))))

    @property
    def torque(self) -> bool:
        return bool(self.table[dxl.ADDR_TORQUE_ENABLE])

    @property
    def watchdog_tripped(self) -> bool:
        return self.table[dxl.ADDR_BUS_WATCHDOG] == 0xFF

    def profile_limits(self) -> tuple[float, float]:
        """(speed counts/s, acceleration counts/s^2); inf = unlimited."""
        v = struct.unpack_from("<I", self.table, dxl.ADDR_PROFILE_VELOCITY)[0]
        a = struct.unpack_from("<I", self.table, dxl.ADDR_PROFILE_ACCELERATION)[0]
        vmax = (v * dxl.VELOCITY_UNIT_RPM if v else MAX_SPEED_RPM) / 60.0 * self.cpr
        amax = a * dxl.ACCELERATION_UNIT_RPM2 / 3600.0 * self.cpr if a else math.inf
        return vmax, amax

    def advance(self, dt: float) -> None:
        """Own motion: trapezoidal profile towards the goal (no world)."""
        if dt <= 0:
            return
        if not self.torque or self.watchdog_tripped or self.table[dxl.ADDR_HARDWARE_ERROR]:
            self.vel = 0.0
            return
        vmax, amax = self.profile_limits()
        goal = float(self.i32(dxl.ADDR_GOAL_POSITION))
        self.pos, self.vel = trapezoid_step(self.pos, self.vel, goal, vmax, amax, dt)

    def publish(self, pos_counts: float, vel_counts_s: float, noise: float = 0.0) -> None:
        """Refresh the present-state registers."""
        self.set_i32(dxl.ADDR_PRESENT_POSITION, round(pos_counts + noise))
        rpm = vel_counts_s / self.cpr * 60.0
        self.set_i32(dxl.ADDR_PRESENT_VELOCITY, round(rpm / dxl.VELOCITY_UNIT_RPM))
        moving = abs(vel_counts_s) > 1.0
        self.table[dxl.ADDR_MOVING] = 1 if moving else 0

    def writable(self, addr: int, n: int) -> int:
        """Error code for a WRITE of n bytes at addr (0 = allowed)."""
        if addr + n > TABLE_SIZE:
            return dxl.ERR_ACCESS
        if addr < dxl.EEPROM_END and self.torque:
            return dxl.ERR_ACCESS  # EEPROM is locked while torque is on
        ro = set(range(0, 7)) | {dxl.ADDR_HARDWARE_ERROR} | set(range(120, 148))
        if any(a in ro for a in range(addr, addr + n)):
            return dxl.ERR_ACCESS
        goal_area = set(range(100, 120))
        if self.watchdog_tripped and any(a in goal_area for a in range(addr, addr + n)):
            return dxl.ERR_RANGE  # goals are refused until the watchdog is cleared
        return 0


class DxlBusSim(SimulatedBus):
    """Servos with the given IDs behind one pty. ``start()`` serves in a thread."""

    what = "dxl sim"

    def __init__(self, ids=(1, 2, 3, 4), world=None, model: int = 1020,
                 counts_per_rev: int = 4096, faults: DxlFaults | None = None, tick_s: float = 0.002) -> None:
        super().__init__(ids, world, counts_per_rev, faults or DxlFaults(), tick_s)
        self.servos = {i: ServoSim(i, model, counts_per_rev) for i in ids}
        self.parser = dxl.Parser()
        self.master_fd, self._slave_fd = os.openpty()
        tty.setraw(self._slave_fd)
        self.port = os.ttyname(self._slave_fd)
        self._last = time.monotonic()
        self.lock = threading.Lock()  # guards the tables against test-side inspection
        self.connected = True
        self.counters = {"instructions": 0, "replies": 0, "dropped": 0, "corrupted": 0, "watchdog_trips": 0}

    # -- lifetime -----------------------------------------------------------------
    def start(self) -> DxlBusSim:
        self._serve_in_thread(self.serve, "dxl-sim")
        return self

    def stop(self) -> None:
        self._stop_serving()
        self.disconnect()

    def disconnect(self) -> None:
        """Pull the cable: both ends of the pty close, the backend sees a hang-up."""
        with self.lock:
            if not self.connected:
                return
            self.connected = False
            for fd in (self.master_fd, self._slave_fd):
                with contextlib.suppress(OSError):
                    os.close(fd)

    # -- the serving loop -----------------------------------------------------------
    def serve(self) -> None:
        while self.connected:
            stopping = self._stop.is_set()  # one last pass: what was sent before stop() counts
            try:
                ready, _, _ = select.select([self.master_fd], [], [], self.tick_s)
                data = b""
                while ready:  # everything that is waiting, before the watchdog is judged
                    data += os.read(self.master_fd, 4096)
                    ready, _, _ = select.select([self.master_fd], [], [], 0)
            except (OSError, ValueError):
                if not self.connected:
                    return
                time.sleep(self.tick_s)  # EIO while no one has the slave open
                continue
            with self.lock:
                # Packets first: bytes that waited in the pty while this thread was not
                # scheduled still count as heard before the watchdog is judged.
                if data:
                    for pkt in self.parser.feed(data):
                        self._handle(pkt)
                self._tick()
            if stopping:
                return

    def _tick(self) -> None:
        now = time.monotonic()
        for s in self.servos.values():
            wd = s.table[dxl.ADDR_BUS_WATCHDOG]
            deadline = s.last_rx + wd * dxl.WATCHDOG_UNIT_MS / 1000.0
            if s.torque and 0 < wd < 0x80 and now > deadline:
                # A servo's MCU is never descheduled: it stops at the deadline itself, even
                # when this thread runs late. Move it up to then, stop it there.
                if self.world is None:
                    s.advance(max(0.0, deadline - self._last))
                self._trip(s, deadline)
        dt, self._last = now - self._last, now
        if self.world is None:
            for s in self.servos.values():
                s.advance(dt)  # a tripped servo stays where it stopped

    def _trip(self, s: ServoSim, now: float) -> None:
        s.table[dxl.ADDR_BUS_WATCHDOG] = 0xFF
        s.watchdog_tripped_at = now
        self.counters["watchdog_trips"] += 1
        if self.world is None:
            s.set_i32(dxl.ADDR_GOAL_POSITION, round(s.pos))
            s.vel = 0.0
        else:  # hold where the motors are
            pos, _ = self.world.motor_state()
            goals = [s2.i32(dxl.ADDR_GOAL_POSITION) for s2 in self._ordered()]
            idx = self.order.index(s.id)
            goals[idx] = round(pos[idx] * self.cpr / (2 * math.pi))
            self.servos[s.id].set_i32(dxl.ADDR_GOAL_POSITION, goals[idx])
            self.world.command(tuple(g * 2 * math.pi / self.cpr for g in goals))

    def _ordered(self) -> list[ServoSim]:
        return [self.servos[i] for i in self.order]

    def _refresh(self) -> None:
        """Present-state registers from the motion model (or the world) before a reply."""
        noise = self.faults.encoder_noise_counts
        if self.world is None:
            for s in self.servos.values():
                s.publish(s.pos, s.vel, self.rng.gauss(0, noise) if noise else 0.0)
            return
        pos, vel = self.world.motor_state()
        k = self.cpr / (2 * math.pi)
        for s, p, v in zip(self._ordered(), pos, vel):
            s.pos = p * k
            s.publish(p * k, v * k, self.rng.gauss(0, noise) if noise else 0.0)

    # -- instructions ---------------------------------------------------------------
    def _handle(self, pkt: dxl.Packet) -> None:
        if pkt.is_status:
            return
        self.counters["instructions"] += 1
        now = time.monotonic()
        targets = self.order if pkt.dxl_id == dxl.BROADCAST_ID else [pkt.dxl_id]
        # Any instruction that concerns a servo feeds its watchdog (sync packets concern all).
        for i in targets:
            if i in self.servos:
                self.servos[i].last_rx = now
        inst, p = pkt.instruction, pkt.params
        if inst == dxl.PING:
            for i in targets:
                if i in self.servos:
                    s = self.servos[i]
                    self._reply(s, 0, struct.pack("<HB", s.model, s.table[dxl.ADDR_FIRMWARE]))
        elif inst == dxl.READ and pkt.dxl_id in self.servos:
            s = self.servos[pkt.dxl_id]
            if len(p) != 4:
                return self._reply(s, dxl.ERR_LENGTH)
            addr, n = struct.unpack("<HH", p)
            self._read_reply(s, addr, n)
        elif inst == dxl.WRITE:
            if len(p) < 3:
                return self._reply_if(pkt.dxl_id, dxl.ERR_LENGTH)
            addr = p[0] | p[1] << 8
            goals_changed = False
            for i in targets:
                if i in self.servos:
                    err = self._write(self.servos[i], addr, p[2:])
                    goals_changed |= not err and addr <= dxl.ADDR_GOAL_POSITION < addr + len(p) - 2
                    if pkt.dxl_id != dxl.BROADCAST_ID:
                        self._reply(self.servos[i], err)
            if goals_changed:
                self._forward_goals()
        elif inst == dxl.SYNC_WRITE:
            if len(p) < 4:
                return
            addr, n = struct.unpack_from("<HH", p)
            body = p[4:]
            if n == 0 or len(body) % (n + 1):
                return  # malformed: a real servo ignores it too
            changed = False
            for k in range(0, len(body), n + 1):
                s = self.servos.get(body[k])
                if s is not None:
                    s.last_rx = now
                    err = self._write(s, addr, body[k + 1:k + 1 + n])
                    changed |= not err and addr <= dxl.ADDR_GOAL_POSITION < addr + n
            if changed:
                self._forward_goals()
        elif inst == dxl.SYNC_READ:
            if len(p) < 5:
                return
            addr, n = struct.unpack_from("<HH", p)
            for i in p[4:]:
                if i in self.servos:
                    self.servos[i].last_rx = now
                    self._read_reply(self.servos[i], addr, n)
        elif inst == dxl.BULK_READ:
            if len(p) % 5:
                return
            for k in range(0, len(p), 5):
                i, addr, n = struct.unpack_from("<BHH", p, k)
                if i in self.servos:
                    self.servos[i].last_rx = now
                    self._read_reply(self.servos[i], addr, n)
        elif inst == dxl.REBOOT and pkt.dxl_id in self.servos:
            s = self.servos[pkt.dxl_id]
            self._reply(s, 0)
            s.reset()
            self._torque_changed()
        else:
            self._reply_if(pkt.dxl_id, dxl.ERR_INSTRUCTION)

    def _reply_if(self, dxl_id: int, err: int) -> None:
        if dxl_id in self.servos:
            self._reply(self.servos[dxl_id], err)

    def _read_reply(self, s: ServoSim, addr: int, n: int) -> None:
        if addr + n > TABLE_SIZE or n == 0:
            return self._reply(s, dxl.ERR_ACCESS)
        if addr + n > dxl.ADDR_PRESENT_VELOCITY and addr < dxl.ADDR_PRESENT_POSITION + 4:
            self._refresh()
        self._reply(s, 0, bytes(s.table[addr:addr + n]))

    def _write(self, s: ServoSim, addr: int, data: bytes) -> int:
        err = s.writable(addr, len(data))
        if err:
            return err
        was_on = s.torque
        s.table[addr:addr + len(data)] = data
        if addr <= dxl.ADDR_BUS_WATCHDOG < addr + len(data) and not s.watchdog_tripped:
            s.watchdog_tripped_at = None  # cleared (or re-armed) by the master
        if s.torque != was_on:
            if s.torque:  # start from where we are: no jump
                self._refresh()
            self._torque_changed()
        return 0

    def _torque_changed(self) -> None:
        self._world_torque_to(all(s.torque for s in self.servos.values()))

    def _forward_goals(self) -> None:
        self._world_goals(s.i32(dxl.ADDR_GOAL_POSITION) for s in self._ordered())

    def _reply(self, s: ServoSim, err: int, data: bytes = b"") -> None:
        if s.table[dxl.ADDR_HARDWARE_ERROR]:
            err |= dxl.ERR_ALERT
        pkt = bytearray(dxl.status(s.id, err, data))
        f = self.faults
        if f.drop_next > 0 or (f.drop_rate and self.rng.random() < f.drop_rate):
            f.drop_next = max(0, f.drop_next - 1)
            self.counters["dropped"] += 1
            return
        if f.corrupt_next > 0 or (f.corrupt_rate and self.rng.random() < f.corrupt_rate):
            f.corrupt_next = max(0, f.corrupt_next - 1)
            pkt[-3] ^= 0x5A  # a data byte (or the error byte): the CRC no longer matches
            self.counters["corrupted"] += 1
        if f.garbage_rate and self.rng.random() < f.garbage_rate:
            pkt[:0] = bytes(self.rng.randrange(256) for _ in range(self.rng.randrange(1, 12)))
        if f.delay_s:
            time.sleep(f.delay_s)
        self.counters["replies"] += 1
        with contextlib.suppress(OSError):
            os.write(self.master_fd, pkt)

    # -- test helpers -----------------------------------------------------------------
    def inject_hardware_error(self, dxl_id: int, bit: int = 5) -> None:
        """The servo shuts down with a hardware error (bit 5: overload): torque off."""
        with self.lock:
            s = self.servos[dxl_id]
            s.table[dxl.ADDR_HARDWARE_ERROR] |= 1 << bit
            s.table[dxl.ADDR_TORQUE_ENABLE] = 0
            self._torque_changed()

    def snapshot(self, dxl_id: int) -> dict:
        with self.lock:
            s = self.servos[dxl_id]
            return {"pos": s.pos, "vel": s.vel, "goal": s.i32(dxl.ADDR_GOAL_POSITION), "torque": s.torque,
                    "watchdog": s.table[dxl.ADDR_BUS_WATCHDOG], "tripped_at": s.watchdog_tripped_at,
                    "mode": s.table[dxl.ADDR_OPERATING_MODE], "hw_error": s.table[dxl.ADDR_HARDWARE_ERROR]}


def main(argv: list[str] | None = None) -> int:
    import argparse
    import signal

    ap = argparse.ArgumentParser(prog="python -m endolock.hil.dxl_sim", description=__doc__.splitlines()[0])
    ap.add_argument("--ids", default="1,2,3,4", help="servo IDs, comma-separated")
    ap.add_argument("--link", help="also make this path a symlink to the pty slave")
    args = ap.parse_args(argv)
    ids = [int(x) for x in args.ids.split(",") if x.strip()]
    sim = DxlBusSim(ids)
    if args.link:
        if os.path.lexists(args.link):
            os.unlink(args.link)
        os.symlink(sim.port, args.link)
    print(sim.port, flush=True)
    signal.signal(signal.SIGTERM, lambda *_: sim._stop.set())
    with contextlib.suppress(KeyboardInterrupt):
        sim.serve()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
