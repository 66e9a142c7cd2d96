"""`endolock synth KIND --out DIR`: synthetic sequences with exact ground truth.

Each KIND is a module ``endolock.hil.synth_<kind>`` defining ``HELP``,
``add_arguments(parser)`` and ``run(args) -> int``; they are discovered, not listed.
"""

from __future__ import annotations

import importlib
import pkgutil


def kinds() -> dict[str, str]:
    import endolock.hil as hil

    return {m.name.removeprefix("synth_"): f"endolock.hil.{m.name}"
            for m in pkgutil.iter_modules(hil.__path__) if m.name.startswith("synth_")}


def add_parser(sub) -> None:
    p = sub.add_parser("synth", help="write a synthetic sequence with exact ground truth")
    ks = p.add_subparsers(dest="kind", metavar="KIND", required=True, parser_class=type(p))
    for kind, module_name in sorted(kinds().items()):
        module = importlib.import_module(module_name)
        kp = ks.add_parser(kind, help=module.HELP)
        kp.add_argument("--out", required=True, help="output folder (created)")
        module.add_arguments(kp)
        kp.set_defaults(func=module.run)
