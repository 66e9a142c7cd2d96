"""start_simulated_drives: each backend behind its link moves the virtual endoscope."""

import pytest
from endolock.hil.config import HilConfig
from endolock.hil.drives import start_simulated_drives
from endolock.hil.endoscope import VirtualEndoscope
from endolock.hil.simworld import world_lock

from endolock.clock import SimClock
from endolock.types import MotorSetpoints

pytestmark = pytest.mark.timeout(20)


@pytest.mark.parametrize("kind", ["sim", "dynamixel", "cia402"])
def test_the_virtual_scope_moves_through_each_link_on_a_simulated_clock(kind):
    clock = SimClock(0)
    scope = VirtualEndoscope(HilConfig(), clock)
    goal = (0.3, -0.2, 0.5, 0.1)
    with start_simulated_drives(kind, 4, world=scope) as drv:
        assert "advance_to" in vars(scope.plant)  # the loop's own path into the plant is locked too
        drv.enable()
        for _ in range(60):  # 0.6 s of simulated time, far less of wall time
            drv.write(MotorSetpoints(goal, clock.now_ns()))
            state = drv.read()
            clock.advance(10_000_000)
        assert state.ok and state.t_ns == clock.now_ns() - 10_000_000  # stamped by the world's clock
        with world_lock(scope):
            plant = list(scope.plant.pos)
        assert plant == pytest.approx(goal, abs=0.003)  # the plant itself moved
        assert state.positions_rad == pytest.approx(plant, abs=0.003)
    with world_lock(scope):
        assert scope.plant.torque is False  # leaving the block disabled the motors
    assert "advance_to" not in vars(scope.plant)  # and the plant is as it was


def test_unknown_kind_is_a_config_error():
    from endolock.errors import ConfigError

    with pytest.raises(ConfigError, match="expected one of dynamixel, cia402, sim"), \
            start_simulated_drives("ethercat", 4):
        pass
