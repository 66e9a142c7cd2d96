"""`endolock run --config FILE`: the service loop from a deployment file."""

from __future__ import annotations

import signal
import threading
from pathlib import Path


def add_parser(sub) -> None:
    p = sub.add_parser("run", help="run the service loop from a deployment file")
    p.add_argument("--config", type=Path, required=True, help="deployment file (TOML)")
    p.add_argument("--target", help="lock this circle on the first frame: X,Y,R in px (real cameras)")
    p.add_argument("--seconds", type=float, help="override loop.seconds (0 = until stopped)")
    p.add_argument("--record", type=Path, metavar="FILE.mcap", help="record every cycle to MCAP")
    p.set_defaults(func=run)


def parse_target(text: str) -> tuple[float, float, float]:
    from endolock.errors import UserError

    try:
        x, y, r = (float(v) for v in text.split(","))
    except ValueError:
        raise UserError(f"--target {text!r}: expected X,Y,R as three numbers") from None
    if r <= 0:
        raise UserError(f"--target {text!r}: radius must be positive")
    return x, y, r


def run(args) -> int:
    from endolock.config import load_config
    from endolock.errors import UserError
    from endolock.service import build

    cfg = load_config(args.config)
    pick = None
    if args.target:
        target = parse_target(args.target)

        def pick(frame, _t=target):
            h, w = frame.image.shape[:2]
            if not (0 <= _t[0] < w and 0 <= _t[1] < h):
                raise UserError(f"--target {args.target}: outside the {w}x{h} frame")
            return _t

    seconds = cfg.loop.seconds if args.seconds is None else args.seconds
    asm = build(cfg, pick_target=pick)
    recorder = None
    if args.record:
        from endolock.telemetry.recorder import McapRecorder

        try:
            recorder = McapRecorder(args.record)
        except BaseException:
            asm.close()
            raise
        asm.loop.observers.append(recorder.observe(asm.loop, asm.system))
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    try:
        stats = asm.loop.run(duration_s=seconds or None, stop=stop)
    finally:
        if recorder is not None:
            recorder.close()
        asm.close()
    print(f"endolock run: {stats.cycles} cycles, {asm.system.frames_processed} frames, "
          f"{stats.overruns} overruns, stopped by {stats.stopped_by}")
    return 0
