"""The timed loop on the simulated clock: deadlines, overruns, and safety on exceptions."""

import pytest

from endolock.clock import MonotonicClock, SimClock
from endolock.errors import StageError
from endolock.loop import Loop


class Recorder:
    def __init__(self, clock, cost_ns=None, fail_at=None, fail_stage="update"):
        self.clock = clock
        self.cost_ns = cost_ns or {}
        self.fail_at = fail_at
        self.fail_stage = fail_stage
        self.deadlines = []
        self.dts = []
        self.order = []
        self.safe_reason = None

    def _maybe(self, stage, t):
        if self.fail_at is not None and len(self.deadlines) == self.fail_at and stage == self.fail_stage:
            raise RuntimeError("boom")

    def read(self, t):
        self.deadlines.append(t)
        self.order.append("read")
        self._maybe("read", t)

    def update(self, t, dt):
        self.dts.append(dt)
        self.order.append("update")
        self._maybe("update", t)
        self.clock.advance(self.cost_ns.get(len(self.deadlines) - 1, 0))

    def write(self, t):
        self.order.append("write")
        self._maybe("write", t)

    def safe_stop(self, reason):
        self.safe_reason = reason


def test_deadlines_are_absolute_and_stages_run_in_order():
    clock = SimClock(start_ns=1_000)
    sys_ = Recorder(clock, cost_ns={i: 3_000_000 for i in range(10)})  # 3 ms of work per cycle
    stats = Loop(clock, 100.0, sys_).run(cycles=10)
    assert stats.cycles == 10
    assert sys_.deadlines == [1_000 + k * 10_000_000 for k in range(10)]  # no drift from the work
    assert sys_.order[:3] == ["read", "update", "write"]
    assert stats.overruns == 0
    assert sys_.dts == pytest.approx([0.01] * 10)


def test_overrun_is_counted_and_missed_deadlines_skipped_not_bursted():
    clock = SimClock()
    # cycle 2 starts at 20 ms and ends at 55 ms: the deadlines at 30, 40 and 50 ms are gone
    sys_ = Recorder(clock, cost_ns={2: 35_000_000})
    stats = Loop(clock, 100.0, sys_).run(cycles=6)
    assert stats.overruns == 1
    assert stats.skipped_deadlines == 3
    d = sys_.deadlines
    assert d[3] - d[2] == 40_000_000  # resumes on the grid after the late cycle, no burst
    assert all(b - a == 10_000_000 for a, b in zip(d[3:], d[4:]))
    assert sys_.dts[3] == pytest.approx(0.04)  # the controller sees the true elapsed time


def test_duration_stops_on_the_simulated_clock():
    clock = SimClock()
    stats = Loop(clock, 50.0, Recorder(clock)).run(duration_s=1.0)
    assert stats.cycles == 50
    assert stats.stopped_by == "duration"


@pytest.mark.parametrize("stage", ["read", "update", "write"])
def test_exception_in_any_stage_reaches_the_safe_state_first(stage):
    clock = SimClock()
    sys_ = Recorder(clock, fail_at=3, fail_stage=stage)
    loop = Loop(clock, 100.0, sys_)
    with pytest.raises(StageError, match=f"{stage} stage raised RuntimeError: boom"):
        loop.run(cycles=10)
    assert sys_.safe_reason is not None and "boom" in sys_.safe_reason
    assert loop.stats.cycles == 2


def test_spans_are_recorded_per_stage():
    clock = SimClock()
    loop = Loop(clock, 100.0, Recorder(clock))
    loop.run(cycles=5)
    summary = loop.spans.summary()
    assert {"read", "update", "write", "cycle"} <= set(summary)
    assert summary["cycle"]["n"] == 5


def test_observers_run_after_each_cycle():
    clock = SimClock()
    seen = []
    loop = Loop(clock, 10.0, Recorder(clock))
    loop.observers.append(seen.append)
    loop.run(cycles=3)
    assert seen == [0, 100_000_000, 200_000_000]


def test_real_clock_never_wakes_before_the_deadline():
    clock = MonotonicClock()
    target = clock.now_ns() + 2_000_000
    clock.sleep_until(target)
    assert clock.now_ns() >= target


def test_sim_clock_refuses_to_run_backwards():
    clock = SimClock(5)
    clock.sleep_until(3)
    assert clock.now_ns() == 5
    with pytest.raises(ValueError):
        clock.advance(-1)
