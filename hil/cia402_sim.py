"""Simulated CiA 402 servo drives: canopen ``LocalNode``s with their own EDS on a CAN bus.

Each drive is a real CANopen slave: canopen's SDO server and NMT slave answer the backend's
configuration, and this module adds what a drive does beyond that: the PDOs *as mapped by
the master over SDO* (RPDO data latched and applied on SYNC, TPDOs packed from the mapping
objects 0x1A00.. and sent on SYNC), the CiA 402 power state machine driven by the
controlword, cyclic synchronous position and profile position motion, the heartbeat
consumer (0x1016: no heartbeat of the watched node for that long -> EMCY 0x8130 and FAULT,
motion stopped), and EMCY on every fault.

With a ``world`` the targets go to ``world.command`` as they are applied and the actual
positions come from ``world.motor_state``; without one each drive moves by its own profile.

The bus is any python-can interface: ``virtual`` in-process, ``uds`` (endolock.hil.can_uds)
across processes on this machine.
"""

from __future__ import annotations

import contextlib
import math
import struct
import threading
import time
from dataclasses import dataclass
from importlib import resources

import canopen
from endolock.drivers import cia402_states as sm
from endolock.drivers.cia402_states import State
from endolock.hil.simworld import SimulatedBus, trapezoid_step

EDS_NAME = "cia402_drive.eds"


def eds_path() -> str:
    return str(resources.files("endolock.hil").joinpath(EDS_NAME))


@dataclass
class CanFaults:
    """What goes wrong, on demand."""

    drop_next: int = 0  # swallow the next N TPDO frames
    corrupt_next: int = 0  # send the next N TPDO1 frames one byte short (a malformed frame)
    drop_rate: float = 0.0
    delay_s: float = 0.0  # TPDOs this late after the SYNC
    encoder_noise_counts: float = 0.0
    silent: bool = False  # the drive is off the bus (cable pulled): answers nothing
    seed: int = 0


_SIGNED = {0x6064, 0x606C, 0x607A, 0x6060, 0x6061, 0x605A}


class DriveSim:
    """One drive: the LocalNode, its state machine and its motion."""

    def __init__(self, owner: Cia402BusSim, node_id: int, counts_per_rev: int) -> None:
        self.owner = owner
        self.id = node_id
        self.cpr = counts_per_rev
        self.node = canopen.LocalNode(node_id, eds_path())
        self.node.add_read_callback(self._on_read)
        self.node.add_write_callback(self._on_write)
        self.state = State.SWITCH_ON_DISABLED  # after the automatic transition 1
        self.controlword = 0
        self.pos = 0.0  # increments
        self.vel = 0.0
        self.target = 0
        self.pp_goal = 0.0
        self.setpoint_ack = False
        self.error_code = 0
        self.fault_persistent = False
        self.fault_at: float | None = None
        self.last_heartbeat: float | None = None
        self.hb_strikes = 0
        self._rpdo_latched: dict[int, bytes] = {}
        self._rpdo_cobs: dict[int, int] = {}

    # -- object dictionary ----------------------------------------------------------
    def raw(self, index: int, sub: int = 0) -> int:
        data = self.node.get_data(index, sub)
        signed = index in _SIGNED
        return int.from_bytes(data, "little", signed=signed)

    def statusword(self) -> int:
        sw = sm.STATUS_BITS[self.state] | sm.SW_REMOTE
        if self.state in (State.READY_TO_SWITCH_ON, State.SWITCHED_ON, State.OPERATION_ENABLED, State.QUICK_STOP_ACTIVE):
            sw |= sm.SW_VOLTAGE_ENABLED
        if abs(self.target_pos() - self.pos) < 2 and abs(self.vel) < 1:
            sw |= sm.SW_TARGET_REACHED
        if self.setpoint_ack:
            sw |= sm.SW_SETPOINT_ACK
        return sw

    def target_pos(self) -> float:
        return self.pp_goal if self.mode() == sm.MODE_PP else float(self.target)

    def mode(self) -> int:
        return self.raw(0x6060)

    def _on_read(self, index: int, subindex: int, od) -> int | None:
        if index == 0x6041:
            return self.statusword()
        if index == 0x6064:
            n = self.owner.faults.encoder_noise_counts
            return round(self.pos + (self.owner.rng.gauss(0, n) if n else 0.0))
        if index == 0x606C:
            return round(self.vel)
        if index == 0x6061:
            return self.mode()
        if index == 0x603F:
            return self.error_code
        if index == 0x1001:
            return 0x01 if self.state in (State.FAULT, State.FAULT_REACTION_ACTIVE) else 0
        return None

    def _on_write(self, index: int, subindex: int, od, data: bytes) -> None:
        if index == 0x6040:  # an SDO write of the controlword acts at once
            self.owner.after_write(self, int.from_bytes(data, "little"))
        elif index in (0x1400, 0x1401) and subindex == 1:
            self.owner.resubscribe(self, index - 0x1400, int.from_bytes(data, "little"))
        elif index == 0x1016 and subindex == 1:
            self.last_heartbeat = None  # monitoring (re)starts at the next heartbeat (CiA 301)
            value = int.from_bytes(data, "little")
            if value:
                self.owner.watch_heartbeat(0x700 + ((value >> 16) & 0x7F))

    def mapping(self, base: int) -> list[tuple[int, int, int]]:
        n = self.raw(base, 0)
        out = []
        for k in range(1, n + 1):
            v = self.raw(base, k)
            out.append((v >> 16, (v >> 8) & 0xFF, v & 0xFF))
        return out

    # -- PDOs ---------------------------------------------------------------------
    def on_rpdo(self, n: int, data: bytes) -> None:
        self._rpdo_latched[n] = bytes(data)
        if self.raw(0x1400 + n, 2) > 240:  # event-driven RPDO: apply at once
            self.apply_rpdo(n)

    def apply_rpdo(self, n: int) -> None:
        data = self._rpdo_latched.pop(n, None)
        if data is None:
            return
        offset = 0
        cw = None
        for index, sub, bits in self.mapping(0x1600 + n):
            size = bits // 8
            chunk = data[offset:offset + size]
            offset += size
            if len(chunk) != size:
                self.owner.counters["bad_rpdo"] += 1
                return
            if index == 0x6040:
                cw = int.from_bytes(chunk, "little")  # acted on last: it may accept the new target
            else:
                self.node.set_data(index, sub, chunk)
                if index == 0x607A and self.powered and self.mode() == sm.MODE_CSP:
                    self.target = int.from_bytes(chunk, "little", signed=True)
        if cw is not None:
            self.owner.after_write(self, cw, pdo=True)

    def tpdo_frames(self) -> list[tuple[int, bytes]]:
        frames = []
        for n in range(2):
            cob = self.raw(0x1800 + n, 1)
            if cob & 0x80000000:
                continue
            data = b"".join(self.node.get_data(i, s)[: b // 8] for i, s, b in self.mapping(0x1A00 + n))
            frames.append((cob & 0x7FF, data))
        return frames

    # -- state machine --------------------------------------------------------------
    def command(self, cw: int) -> None:
        """The controlword's transition (CiA 402 figure 14), applied to the present state."""
        prev, self.controlword = self.controlword, cw
        s = self.state
        if s is State.FAULT:
            if cw & sm.CW_FAULT_RESET and not prev & sm.CW_FAULT_RESET and not self.fault_persistent:
                self.state, self.error_code = State.SWITCH_ON_DISABLED, 0  # transition 15
                self.fault_at = None
                self.owner.emcy(self, 0x0000)
            return
        if s in (State.FAULT_REACTION_ACTIVE, State.NOT_READY_TO_SWITCH_ON):
            return
        c = cw & 0x8F
        if cw & 0x02 == 0:  # disable voltage: transitions 7, 9, 10, 12
            self.state = State.SWITCH_ON_DISABLED
        elif cw & 0x06 == 0x02:  # quick stop
            if s is State.OPERATION_ENABLED:
                self.state = State.QUICK_STOP_ACTIVE  # transition 11
                self._stop_motion()
                if self.raw(0x605A) in (0, 1, 2, 3, 4):
                    self.state = State.SWITCH_ON_DISABLED  # stopped, then transition 12
            elif s in (State.READY_TO_SWITCH_ON, State.SWITCHED_ON):
                self.state = State.SWITCH_ON_DISABLED
        elif c & 0x87 == 0x06:  # shutdown: transitions 2, 6, 8
            if s in (State.SWITCH_ON_DISABLED, State.SWITCHED_ON, State.OPERATION_ENABLED):
                self.state = State.READY_TO_SWITCH_ON
        elif c == 0x07:  # switch on / disable operation: transitions 3, 5
            if s in (State.READY_TO_SWITCH_ON, State.OPERATION_ENABLED):
                self.state = State.SWITCHED_ON
        elif c == 0x0F and s in (State.SWITCHED_ON, State.READY_TO_SWITCH_ON, State.QUICK_STOP_ACTIVE):
            # enable operation: transitions 4, 16 (and 3+4 in one step)
            self.target = round(self.pos)  # no jump on enabling: hold where we are
            self.pp_goal = self.pos
            self.node.set_data(0x607A, 0, struct.pack("<i", self.target))
            self.state = State.OPERATION_ENABLED
        if self.state is State.OPERATION_ENABLED and self.mode() == sm.MODE_PP:
            new = bool(cw & sm.CW_NEW_SETPOINT)
            if new and not prev & sm.CW_NEW_SETPOINT:
                self.pp_goal = float(self.raw(0x607A))
                self.setpoint_ack = True
            elif not new:
                self.setpoint_ack = False

    def fault(self, code: int, persistent: bool = False, at: float | None = None) -> None:
        """Fault reaction: stop, then FAULT; EMCY with the code. ``at``: when it happened."""
        if self.state is State.FAULT:
            self.fault_persistent |= persistent
            return
        self.state = State.FAULT_REACTION_ACTIVE
        self._stop_motion()
        self.error_code = code
        self.fault_persistent = persistent
        self.fault_at = time.monotonic() if at is None else at
        self.state = State.FAULT
        self.owner.emcy(self, code)

    def _stop_motion(self) -> None:
        self.vel = 0.0
        self.target = round(self.pos)
        self.pp_goal = self.pos

    @property
    def powered(self) -> bool:
        return self.state is State.OPERATION_ENABLED

    def advance(self, dt: float) -> None:
        """Own motion: CSP follows the target within speed limits; PP runs a trapezoid."""
        if dt <= 0 or not self.powered:
            self.vel = 0.0
            return
        if self.mode() == sm.MODE_PP:
            vmax, amax = max(1.0, self.raw(0x6081)), max(1.0, self.raw(0x6083))
        else:
            vmax, amax = 50.0 * self.cpr, math.inf  # the drive's own position loop: fast
        self.pos, self.vel = trapezoid_step(self.pos, self.vel, self.target_pos(), vmax, amax, dt)


class Cia402BusSim(SimulatedBus):
    """Drives with the given node IDs on one CAN bus; a thread checks heartbeats and moves."""

    what = "cia402 sim"

    def __init__(self, node_ids=(1, 2, 3, 4), interface: str = "virtual", channel: str = "endolock",
                 world=None, counts_per_rev: int = 65536, faults: CanFaults | None = None,
                 tick_s: float = 0.002) -> None:
        super().__init__(node_ids, world, counts_per_rev, faults or CanFaults(), tick_s)
        self.interface, self.channel = interface, channel
        self.lock = threading.RLock()
        self.counters = {"syncs": 0, "tpdos": 0, "dropped": 0, "corrupted": 0, "bad_rpdo": 0, "emcy": 0,
                         "heartbeat_faults": 0}
        self.network = canopen.Network()
        self.network.NOTIFIER_CYCLE = 0.05
        self.drives = {i: DriveSim(self, i, counts_per_rev) for i in node_ids}
        self._last = time.monotonic()
        self._hb_cobs: set[int] = set()

    # -- lifetime -----------------------------------------------------------------
    def start(self) -> Cia402BusSim:
        self.network.connect(interface=self.interface, channel=self.channel, receive_own_messages=False)
        for d in self.drives.values():
            self.network.add_node(d.node)
            for n in range(2):
                self.resubscribe(d, n, d.raw(0x1400 + n, 1))
        self.network.subscribe(0x80, self._on_sync)
        self.network.subscribe(0x000, self._on_nmt)
        for d in self.drives.values():
            d.node.nmt.state = "PRE-OPERATIONAL"  # boot-up message
        self._serve_in_thread(self._run, "cia402-sim")
        return self

    def stop(self) -> None:
        self._stop_serving()
        for d in self.drives.values():
            d.node.nmt.stop_heartbeat()
        self.network.disconnect()

    # -- bus callbacks (the network's notifier thread) ------------------------------------
    def resubscribe(self, d: DriveSim, n: int, cob: int) -> None:
        old = d._rpdo_cobs.pop(n, None)
        if old is not None:
            self.network.unsubscribe(old)
        if not cob & 0x80000000:
            cob &= 0x7FF
            d._rpdo_cobs[n] = cob
            self.network.subscribe(cob, lambda can_id, data, ts, d=d, n=n: self._on_rpdo(d, n, data))

    def _operational(self, d: DriveSim) -> bool:
        return d.node.nmt.state == "OPERATIONAL" and not self.faults.silent

    def _on_rpdo(self, d: DriveSim, n: int, data: bytes) -> None:
        with self.lock:
            if self._operational(d):
                d.on_rpdo(n, data)

    def _on_nmt(self, can_id, data, ts) -> None:
        # After canopen's NmtSlave has changed state: a drive that leaves OPERATIONAL while
        # powered stops (CiA 402: NMT stop is a communication error).
        with self.lock:
            for d in self.drives.values():
                if d.powered and d.node.nmt.state != "OPERATIONAL":
                    d.fault(0x8100)

    def watch_heartbeat(self, cob: int) -> None:
        if cob not in self._hb_cobs:
            self._hb_cobs.add(cob)
            self.network.subscribe(cob, self._on_heartbeat)

    def _on_heartbeat(self, can_id, data, ts) -> None:
        now = time.monotonic()
        with self.lock:
            for d in self.drives.values():
                hb = d.raw(0x1016, 1)
                if hb and (hb >> 16) & 0x7F == can_id - 0x700:
                    d.last_heartbeat = now

    def _on_sync(self, can_id, data, ts) -> None:
        with self.lock:
            if self.faults.silent:
                return
            self.counters["syncs"] += 1
            self._advance()
            for d in self.drives.values():
                if self._operational(d):
                    for n in range(2):
                        if d.raw(0x1400 + n, 2) <= 240:
                            d.apply_rpdo(n)
            self._torque_changed()
            self._forward()
            self._refresh()
            frames = [f for d in self.drives.values() if self._operational(d) for f in d.tpdo_frames()]
        if self.faults.delay_s:  # late answers, without holding up the rest of the bus
            timer = threading.Timer(self.faults.delay_s, self._send_tpdos, (frames,))
            timer.daemon = True
            timer.start()
        else:
            self._send_tpdos(frames)

    def _send_tpdos(self, frames: list[tuple[int, bytes]]) -> None:
        for k, (cob, payload) in enumerate(frames):
            f = self.faults
            if f.drop_next > 0 or (f.drop_rate and self.rng.random() < f.drop_rate):
                f.drop_next = max(0, f.drop_next - 1)
                self.counters["dropped"] += 1
                continue
            if f.corrupt_next > 0 and k % 2 == 0:
                f.corrupt_next -= 1
                payload = payload[:-1]
                self.counters["corrupted"] += 1
            self.counters["tpdos"] += 1
            with contextlib.suppress(Exception):  # a bus gone down: the master sees silence
                self.network.send_message(cob, payload)

    def after_write(self, d: DriveSim, cw: int, pdo: bool = False) -> None:
        with self.lock:
            d.command(cw)
            if not pdo:
                self._torque_changed()

    def emcy(self, d: DriveSim, code: int) -> None:
        self.counters["emcy"] += 1
        register = 0x01 if code else 0x00
        with contextlib.suppress(Exception):
            d.node.emcy.send(code, register)

    # -- motion -----------------------------------------------------------------------
    def _torque_changed(self) -> None:
        if self._world_torque_to(all(d.powered for d in self.drives.values())) and self._world_torque:
            self._refresh()  # start from where the world's motors are: no jump
            for d in self.drives.values():
                d.target, d.pp_goal = round(d.pos), d.pos

    def _forward(self) -> None:
        self._world_goals(self.drives[i].target_pos() for i in self.order)

    def _refresh(self) -> None:
        if self.world is None:
            return
        pos, vel = self.world.motor_state()
        k = self.cpr / (2 * math.pi)
        for i, p, v in zip(self.order, pos, vel):
            self.drives[i].pos, self.drives[i].vel = p * k, v * k

    def _advance(self) -> None:
        now = time.monotonic()
        dt, self._last = now - self._last, now
        if self.world is None:
            for d in self.drives.values():
                d.advance(dt)

    def _run(self) -> None:
        last = time.monotonic()
        while not self._stop.wait(self.tick_s):
            now = time.monotonic()
            # A tick that comes late means this process was not scheduled: frames may be
            # waiting unread, so judge heartbeats only after an on-time tick.
            on_time, last = now - last < 5 * self.tick_s, now
            with self.lock:
                self._watch_heartbeats(on_time)
                self._advance()
                for d in self.drives.values():  # the automatic transitions 1 and 14
                    if d.state is State.NOT_READY_TO_SWITCH_ON:
                        d.state = State.SWITCH_ON_DISABLED
                    elif d.state is State.FAULT_REACTION_ACTIVE:
                        d.state = State.FAULT

    def _watch_heartbeats(self, on_time: bool = True) -> None:
        now = time.monotonic()
        for d in self.drives.values():
            hb = d.raw(0x1016, 1)
            if not hb:
                continue
            ms = hb & 0xFFFF
            late = bool(ms and d.last_heartbeat is not None and now - d.last_heartbeat > ms / 1000.0)
            if not (late and on_time):
                d.hb_strikes = 0
                continue
            # two on-time ticks in a row must agree: the bus reader had its chance in between
            d.hb_strikes += 1
            if d.hb_strikes >= 2:
                d.hb_strikes = 0
                # The drive's own firmware faults at the deadline, however late this thread
                # noticed: move it up to then, fault it there.
                deadline = d.last_heartbeat + ms / 1000.0
                d.last_heartbeat = None  # one fault per loss; monitoring resumes on the next heartbeat
                if d.state is not State.FAULT:
                    self.counters["heartbeat_faults"] += 1
                    if self.world is None:
                        d.advance(max(0.0, deadline - self._last))
                    d.fault(sm.EMCY_HEARTBEAT, at=deadline)
                    self._torque_changed()

    # -- test helpers -------------------------------------------------------------------
    def inject_fault(self, node_id: int, code: int = sm.EMCY_OVERCURRENT, persistent: bool = False) -> None:
        with self.lock:
            self.drives[node_id].fault(code, persistent)
            self._torque_changed()

    def clear_persistent(self, node_id: int) -> None:
        with self.lock:
            self.drives[node_id].fault_persistent = False

    def force_state(self, node_id: int, state: State) -> None:
        with self.lock:
            d = self.drives[node_id]
            d.state = state
            if state is State.FAULT:
                d.error_code = d.error_code or 0x1000
            self._torque_changed()

    def snapshot(self, node_id: int) -> dict:
        with self.lock:
            d = self.drives[node_id]
            return {"state": d.state, "pos": d.pos, "vel": d.vel, "target": d.target_pos(), "mode": d.mode(),
                    "error_code": d.error_code, "fault_at": d.fault_at, "nmt": d.node.nmt.state,
                    "consumer": d.raw(0x1016, 1)}
