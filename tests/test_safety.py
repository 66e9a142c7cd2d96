from endolock.safety import SafetyFilter
from endolock.types import DriveFault, MotorSetpoints, MotorState

STATE = MotorState((0.0, 0.0), (0.0, 0.0), enabled=True)


def _f(**kw):
    opts = dict(position_limit_rad=(1.0, 1.0), rate_limit_rad_s=(2.0, 2.0), stale_s=0.2)
    opts.update(kw)
    f = SafetyFilter(**opts)
    f.reset(STATE, 0)
    return f


def test_rate_and_position_limits_clip_the_goal():
    f = _f()
    v = f.filter(MotorSetpoints((0.5, -0.01)), STATE, 10_000_000, 0.1)
    assert v.setpoints.positions_rad == (0.2, -0.01)  # 2 rad/s * 0.1 s
    for k in range(2, 10):
        v = f.filter(MotorSetpoints((5.0, 0.0)), STATE, k * 10_000_000, 1.0)
    assert v.setpoints.positions_rad[0] == 1.0
    assert f.limited > 0


def test_stale_measurement_holds_the_last_goal():
    f = _f()
    f.measurement(True, 0)
    v = f.filter(MotorSetpoints((0.1, 0.1)), STATE, 100_000_000, 0.1)
    assert not v.holding
    v = f.filter(MotorSetpoints((0.2, 0.2)), STATE, 300_000_001, 0.1)
    assert v.holding and v.reason == "stale measurement"
    assert v.setpoints.positions_rad == (0.1, 0.1)


def test_lost_target_and_faults_and_estop():
    f = _f(lost_action="disable")
    assert f.filter(MotorSetpoints((0.1, 0.1)), STATE, 0, 0.1, target_lost=True).setpoints is None
    g = _f()
    held = g.filter(MotorSetpoints((0.1, 0.1)), STATE, 0, 0.1, target_lost=True)
    assert held.holding and held.setpoints.positions_rad == (0.0, 0.0)
    faulted = MotorState((0.0, 0.0), (0.0, 0.0), fault=DriveFault.DRIVE, detail="overload")
    v = g.filter(MotorSetpoints((0.1, 0.1)), faulted, 0, 0.1)
    assert v.setpoints is None and "overload" in v.reason
    g.estop()
    assert g.filter(MotorSetpoints((0.0, 0.0)), STATE, 0, 0.1).reason == "e-stop"
