"""The whole closed loop as a latency profile: per-stage time of the demo's run on the
simulated clock (deadlines virtual, compute real), and how well it held the target."""

from __future__ import annotations

SECTION = "loop"
HELP = "end-to-end cycle time and lock error of the closed loop on the virtual endoscope"


def run(args) -> dict:
    from endolock.config import default_config
    from endolock.demo import run_demo, with_overrides

    seconds = 4.0 if args.quick else 20.0
    out = {}
    for drives in ("sim", "dynamixel", "cia402"):  # the same loop through each link
        s = run_demo(with_overrides(default_config(), seconds=seconds, seed=args.seed), drives=drives)
        cycle = s["stages"]["cycle"]
        row = {
            "ms_p50": cycle["p50_ms"],
            "ms_p99": cycle["p99_ms"],
            "final_lock_error_px": s["final_lock_error_px"],
            "mean_lock_error_px": s["mean_lock_error_px"],
            "frames": s["frames"],
        }
        for stage in ("capture", "measure", "control", "safety", "drive_write"):
            if stage in s["stages"]:
                row[f"{stage}_ms_p50"] = s["stages"][stage]["p50_ms"]
                row[f"{stage}_ms_p99"] = s["stages"][stage]["p99_ms"]
        out[f"demo-{drives}"] = row
    return out
