"""How the target board moves: profiles t → BoardPose, chosen by name.

Every profile returns to rest smoothly where it ends, so that a run can be judged on a
settled final error as well as on its tracking during motion.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class BoardPose:
    offset_mm: tuple[float, float] = (0.0, 0.0)  # in-plane translation of the board
    angle_rad: float = 0.0  # in-plane rotation about the target centre
    dz_mm: float = 0.0  # towards (−) or away from (+) the camera


Profile = Callable[[float, float, float], BoardPose]  # (t_s, amplitude_mm, period_s)


def static(t: float, amp: float, period: float) -> BoardPose:
    return BoardPose()


def demo(t: float, amp: float, period: float) -> BoardPose:
    """Still for 2 s (the loop pulls the target to the centre), then one loop of a
    circle-like path over ``period`` seconds, then still again."""
    if t < 2.0 or t > 2.0 + period:
        return BoardPose()
    s = (t - 2.0) / period
    return BoardPose(offset_mm=(amp * math.sin(2 * math.pi * s), 0.5 * amp * (1 - math.cos(2 * math.pi * s))))


def step(t: float, amp: float, period: float) -> BoardPose:
    return BoardPose(offset_mm=(amp if t >= 1.0 else 0.0, 0.0))


def circle(t: float, amp: float, period: float) -> BoardPose:
    w = 2 * math.pi * t / period
    return BoardPose(offset_mm=(amp * math.sin(w), amp * (1 - math.cos(w))))


def horizontal(t: float, amp: float, period: float) -> BoardPose:
    return BoardPose(offset_mm=(amp * math.sin(2 * math.pi * t / period), 0.0))


def vertical(t: float, amp: float, period: float) -> BoardPose:
    return BoardPose(offset_mm=(0.0, amp * math.sin(2 * math.pi * t / period)))


PROFILES: dict[str, Profile] = {
    "static": static,
    "demo": demo,
    "step": step,
    "circle": circle,
    "horizontal": horizontal,
    "vertical": vertical,
}
