"""Small statistics shared by the benchmark sections."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

import numpy as np


def percentiles_ms(samples_ns: Sequence[int]) -> dict[str, float]:
    a = np.asarray(samples_ns, dtype=np.float64) / 1e6
    if a.size == 0:
        return {"ms_p50": float("nan"), "ms_p99": float("nan")}
    return {"ms_p50": float(np.percentile(a, 50)), "ms_p99": float(np.percentile(a, 99))}


def time_calls(fn: Callable[[], object], repeats: int, warmup: int = 3) -> list[int]:
    """Wall time of each call in ns (perf_counter_ns), after a few warm-up calls."""
    for _ in range(warmup):
        fn()
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter_ns()
        fn()
        out.append(time.perf_counter_ns() - t0)
    return out


def single_thread() -> None:
    """One thread for OpenCV and BLAS, so figures compare methods, not core counts."""
    import cv2

    cv2.setNumThreads(1)
    try:
        from threadpoolctl import threadpool_limits

        threadpool_limits(1)
    except ImportError:
        pass
