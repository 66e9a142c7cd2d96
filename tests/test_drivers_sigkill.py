"""The service dies (SIGKILL) mid-motion: the drives stop by their own watchdog in 100 ms.

The simulator runs in this process; the service is a child process talking to it over a
real link (pty / Unix-socket CAN), moving the motors towards a far goal they would keep
driving to. Times are taken on the simulator side (see endolock.hil.killtest).
"""

import pytest
from endolock.drivers.cia402_states import State
from endolock.hil.killtest import sigkill_stop

pytestmark = pytest.mark.timeout(30)


def test_dynamixel_servos_stop_by_their_bus_watchdog():
    r = sigkill_stop("dynamixel")
    assert r["moving"], "the servos were not moving when the service was killed"
    assert r["stopped"]
    assert max(r["stop_s"]) < 0.100
    for snap in r["snapshots"]:
        assert snap["vel"] == 0.0 and snap["watchdog"] == 0xFF
        assert snap["goal"] == round(snap["pos"])  # holding where it stopped, not at the far goal
    assert r["still"]


def test_cia402_drives_fault_on_heartbeat_loss():
    r = sigkill_stop("cia402")
    assert r["moving"], "the drives were not moving when the service was killed"
    assert r["stopped"]
    assert max(r["stop_s"]) < 0.100
    for snap in r["snapshots"]:
        assert snap["state"] is State.FAULT and snap["error_code"] == 0x8130 and snap["vel"] == 0.0
        assert abs(snap["target"] - snap["pos"]) < 1  # the far target was dropped
    assert r["still"]
