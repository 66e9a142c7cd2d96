"""The drivers benchmark section runs and reports the contract's keys."""

from types import SimpleNamespace

import pytest

from endolock.bench import sections

pytestmark = pytest.mark.timeout(30)


def test_quick_drivers_section_reports_cycle_times_for_every_backend():
    section = sections()["drivers"]
    out = section.run(SimpleNamespace(quick=True, seed=0))
    assert set(out) == {"dynamixel-pty", "cia402-virtual", "cia402-uds", "sim"}
    for metrics in out.values():
        assert 0 < metrics["ms_p50"] <= metrics["ms_p99"] == metrics["cycle_ms_p99"]
        assert metrics["retries"] < 0.05 * metrics["cycles"]  # a busy machine may cost a retry
        assert metrics["faulted_cycles"] < 0.05 * metrics["cycles"]
    assert out["dynamixel-pty"]["wire_ms"] == pytest.approx(1.28)  # 128 bytes at 1 Mbaud
