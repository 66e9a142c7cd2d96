"""`endolock drives scan|check`: bring-up tools for the motor buses.

    endolock drives scan  --backend dynamixel --port /dev/ttyUSB0 [--baud 1000000]
    endolock drives scan  --backend cia402 --interface socketcan --channel can0
    endolock drives check --backend dynamixel --port /dev/ttyUSB0 --id 1 [--move-rad 0.1]

``--sim`` starts simulated drives behind a real pty / virtual CAN bus instead, so both
commands can be shown without hardware. Exit 2 with one line when the port or interface
is absent; exit 1 when a drive fails its check.
"""

from __future__ import annotations

import contextlib
import sys
import time

from endolock.errors import UserError

DXL_BAUDS = (9600, 57600, 115200, 1_000_000, 2_000_000, 3_000_000, 4_000_000, 4_500_000)


def add_parser(sub) -> None:
    p = sub.add_parser("drives", help="scan a motor bus for drives, or check one drive (bring-up)")
    verbs = p.add_subparsers(dest="verb", metavar="VERB")
    for verb, text in (("scan", "list every drive that answers: one line per ID, id=N model=..."),
                       ("check", "enable one drive, make a small move, read it back, disable, report")):
        v = verbs.add_parser(verb, help=text, description=text)
        v.add_argument("--backend", required=True, choices=("dynamixel", "cia402"))
        v.add_argument("--port", help="dynamixel: serial device, e.g. /dev/ttyUSB0")
        v.add_argument("--baud", type=int, default=1_000_000, help="dynamixel: baud rate (default 1000000)")
        v.add_argument("--interface", default="socketcan", help="cia402: python-can interface (default socketcan)")
        v.add_argument("--channel", help="cia402: python-can channel, e.g. can0")
        v.add_argument("--bitrate", type=int, default=1_000_000, help="cia402: CAN bit rate (default 1000000)")
        v.add_argument("--sim", action="store_true", help="talk to simulated drives (IDs 1-4) instead of hardware")
        if verb == "check":
            v.add_argument("--id", type=int, required=True, help="servo ID / CAN node ID to check")
            v.add_argument("--move-rad", type=float, default=0.1, help="size of the test move in radians (default 0.1)")
        v.set_defaults(func=run)
    p.set_defaults(func=lambda args: p.print_help() or 2)


def run(args) -> int:
    from endolock.errors import DriverError

    _validate(args)
    with _link(args) as where:
        try:
            return scan(args, where) if args.verb == "scan" else check(args, where)
        except UserError:
            raise
        except DriverError as exc:
            print(f"endolock: {exc}", file=sys.stderr)
            return 1


def _validate(args) -> None:
    if args.backend == "dynamixel":
        if args.baud not in DXL_BAUDS:
            raise UserError(f"--baud {args.baud}: expected one of {', '.join(map(str, DXL_BAUDS))}")
        if not args.sim and not args.port:
            raise UserError("--backend dynamixel needs --port PORT (or --sim)")
    else:
        if not args.sim and not args.channel:
            raise UserError("--backend cia402 needs --channel CH (or --sim)")
    if args.verb == "check":
        top = 252 if args.backend == "dynamixel" else 127
        if not 1 <= args.id <= top:
            raise UserError(f"--id {args.id}: expected 1..{top}")
        if not 0 < abs(args.move_rad) <= 1.0:
            raise UserError(f"--move-rad {args.move_rad}: expected a size up to 1 rad")


@contextlib.contextmanager
def _link(args):
    """Where to talk: the user's port / channel, or a simulator started here."""
    if not args.sim:
        yield args.port if args.backend == "dynamixel" else args.channel
        return
    if args.backend == "dynamixel":
        from endolock.hil.dxl_sim import DxlBusSim

        with DxlBusSim([1, 2, 3, 4]) as sim:
            yield sim.port
    else:
        import uuid

        from endolock.hil.cia402_sim import Cia402BusSim

        args.interface = "virtual"
        channel = f"drives-sim-{uuid.uuid4().hex[:8]}"
        with Cia402BusSim((1, 2, 3, 4), channel=channel):
            yield channel


def scan(args, where: str) -> int:
    if args.backend == "dynamixel":
        from endolock.drivers import dxl_protocol as dxl
        from endolock.drivers.dynamixel import scan as dxl_scan

        found = dxl_scan(where, args.baud)
        for i, model, fw in found:
            print(f"id={i} model={dxl.MODELS.get(model, 'unknown')} ({model}) firmware={fw}")
        what = f"{where} at {args.baud} baud"
    else:
        from endolock.drivers.cia402 import scan as can_scan

        found = can_scan(args.interface, where, args.bitrate)
        for i, name, product in found:
            print(f"id={i} model={name} product=0x{product:08X}")
        what = f"{args.interface} {where}"
    if not found:
        print(f"endolock: no drive answered on {what}", file=sys.stderr)
        return 1
    return 0


def check(args, where: str) -> int:
    from endolock.types import MotorSetpoints

    if args.backend == "dynamixel":
        from endolock.drivers.dynamixel import DynamixelDriver

        drv = DynamixelDriver(1, port=where, baud=args.baud, ids=(args.id,))
        tol = 2 * 3.1416 / drv.cfg.counts_per_rev * 3
    else:
        from endolock.drivers.cia402 import Cia402Driver

        drv = Cia402Driver(1, interface=args.interface, channel=where, bitrate=args.bitrate, node_ids=(args.id,))
        tol = 2 * 3.1416 / drv.cfg.counts_per_rev * 10
    with drv:
        drv.enable()
        start = drv.read()
        if not start.ok:
            print(f"id={args.id} FAILED: {start.detail}")
            return 1
        goal = start.positions_rad[0] + args.move_rad
        t0 = time.monotonic()
        state = start
        while time.monotonic() - t0 < 3.0:
            drv.write(MotorSetpoints((goal,)))
            state = drv.read()
            settled = abs(state.positions_rad[0] - goal) <= tol / 2 and abs(state.velocities_rad_s[0]) < 1e-3
            if not state.ok or settled:
                break
        elapsed = time.monotonic() - t0
        drv.disable()
        stats = drv.stats()
    moved = state.positions_rad[0] - start.positions_rad[0]
    if not state.ok:
        print(f"id={args.id} FAILED: {state.detail}")
        return 1
    if abs(moved - args.move_rad) > tol:
        print(f"id={args.id} FAILED: asked {args.move_rad:+.4f} rad, moved {moved:+.4f} rad in {elapsed:.2f} s")
        return 1
    print(f"id={args.id} ok: enabled, moved {moved:+.4f} rad (asked {args.move_rad:+.4f}) in {elapsed:.2f} s, "
          f"disabled; link {_fmt(stats)}")
    return 0


def _fmt(stats: dict) -> str:
    keep = ("transactions", "syncs", "retries", "timeouts", "crc_errors", "bad_frames", "emcy")
    return ", ".join(f"{k} {v}" for k, v in stats.items() if k in keep)
