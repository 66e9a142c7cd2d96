"""`endolock bench [--section NAME] [--json FILE]`: speed and accuracy of every estimator
and its baselines, side by side in one run."""

from __future__ import annotations

import json
import math
import platform
import sys
import time
from pathlib import Path

from endolock.errors import UserError


def add_parser(sub) -> None:
    p = sub.add_parser("bench", help="benchmark every estimator against its baselines")
    p.add_argument("--section", action="append", help="run only this section (repeatable); default all")
    p.add_argument("--json", type=Path, help="write all figures to this JSON file")
    p.add_argument("--quick", action="store_true", help="fewer frames and repeats: a smoke run, not a measurement")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=run)


def run(args) -> int:
    from endolock.bench import sections
    from endolock.bench._stats import single_thread

    available = sections()
    chosen = args.section or list(available)
    for name in chosen:
        if name not in available:
            raise UserError(f"--section {name}: expected one of {', '.join(available)}")
    single_thread()
    results: dict[str, dict] = {}
    for name in chosen:
        t0 = time.perf_counter()
        print(f"== {name}", flush=True)
        results[name] = available[name].run(args)
        _print_section(results[name])
        print(f"   ({time.perf_counter() - t0:.1f} s)", flush=True)
    if args.json:
        meta = {"python": sys.version.split()[0], "machine": platform.machine(),
                "command": "endolock " + " ".join(sys.argv[1:]), "quick": bool(args.quick)}
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({**results, "_meta": meta}, indent=2, default=_jsonable) + "\n")
    return 0


def _jsonable(x):
    try:
        return float(x)
    except (TypeError, ValueError):
        return str(x)


def _print_section(section: dict) -> None:
    keys: list[str] = []
    for metrics in section.values():
        for k, v in metrics.items():
            if k not in keys and isinstance(v, (int, float)):
                keys.append(k)
    width = max([len(m) for m in section] + [6])
    print("   " + "method".ljust(width) + "".join(k.rjust(max(12, len(k) + 2)) for k in keys))
    for method, metrics in section.items():
        cells = []
        for k in keys:
            v = metrics.get(k)
            w = max(12, len(k) + 2)
            if isinstance(v, (int, float)) and not (isinstance(v, float) and math.isnan(v)):
                cells.append(f"{v:.4g}".rjust(w))
            else:
                cells.append("—".rjust(w))
        print("   " + method.ljust(width) + "".join(cells))
