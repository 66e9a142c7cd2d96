
import pytest
from endolock.controllers.pid import PID


def _plant_run(pid, setpoint, steps, dt=0.01, gain=1.0, y0=0.0, tau=0.1):
    """A first-order plant under the PID; returns (outputs, measurements)."""
    y = y0
    us, ys = [], []
    for _ in range(steps):
        u = pid.update(setpoint, y, dt)
        y += (gain * u - y) * dt / tau
        us.append(u)
        ys.append(y)
    return us, ys


@pytest.mark.parametrize("mode", ["clamp", "backcalc"])
def test_antiwindup_bounds_the_integral_and_overshoot(mode):
    # the plant can reach at most 1.0 (output limit), the setpoint asks for 2.0 for a while
    pid = PID(1.0, 5.0, output_limit=1.0, antiwindup=mode)
    _plant_run(pid, 2.0, 300)
    wound = pid.integral
    # unprotected, the integral would reach ki·(2 − 1)·3 s = 15 while saturated
    assert wound < 2.0
    # now a reachable setpoint: recovery without the long saturated excursion
    us, ys = _plant_run(pid, 0.5, 200, y0=1.0)
    assert max(ys[20:]) < 1.0
    assert abs(ys[-1] - 0.5) < 0.02


def test_output_and_slew_limits():
    pid = PID(10.0, output_limit=(-0.5, 2.0), slew_limit=5.0)
    out = [pid.update(1.0, 0.0, 0.01) for _ in range(100)]
    assert max(out) == pytest.approx(2.0)
    assert all(abs(b - a) <= 5.0 * 0.01 + 1e-12 for a, b in zip(out, out[1:]))
    assert min(PID(10.0, output_limit=(-0.5, 2.0)).update(-1.0, 0.0, 0.01) for _ in range(3)) == -0.5


def test_no_derivative_kick_on_setpoint_step():
    pid = PID(1.0, 0.0, 0.5, setpoint_weight=1.0)
    pid.update(0.0, 0.0, 0.01)
    u = pid.update(1.0, 0.0, 0.01)  # setpoint steps, measurement does not move
    assert u == pytest.approx(1.0)  # P only; a derivative on the error would add 0.5/0.01
    assert pid.derivative == 0.0


def test_derivative_acts_on_the_measurement_filtered():
    pid = PID(0.0, 0.0, 1.0, derivative_filter_n=10.0)
    pid.update(0.0, 0.0, 0.01)
    u = pid.update(0.0, 0.01, 0.01)  # measurement rises at 1/s
    assert -1.0 < u < 0.0  # opposes the motion, smoothed by the 0.1 s filter
    for _ in range(100):
        y = pid._last_y + 0.01
        u = pid.update(0.0, y, 0.01)
    assert u == pytest.approx(-1.0, rel=1e-3)


def test_setpoint_weighting_softens_the_p_reaction():
    full = PID(2.0).update(1.0, 0.0, 0.01)
    weighted = PID(2.0, setpoint_weight=0.25).update(1.0, 0.0, 0.01)
    assert full == 2.0 and weighted == pytest.approx(0.5)


def test_bumpless_transfer():
    pid = PID(2.0, 1.0, 0.1)
    pid.track(0.7, setpoint=1.0, measurement=0.4)  # manual mode was outputting 0.7
    u = pid.update(1.0, 0.4, 0.01)
    assert u == pytest.approx(0.7 + 1.0 * 0.6 * 0.01)  # only one integration step away


def test_reset_forgets():
    pid = PID(1.0, 1.0)
    for _ in range(10):
        pid.update(1.0, 0.0, 0.1)
    pid.reset()
    assert pid.integral == 0.0 and pid.update(0.0, 0.0, 0.1) == 0.0


def test_dt_must_be_positive():
    with pytest.raises(ValueError):
        PID(1.0).update(0.0, 0.0, 0.0)
