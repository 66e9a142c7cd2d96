from endolock.motion_check import MotionCheck, MotionCheckConfig, MotionStatus
from endolock.types import PoseDelta


def pd(t=(0.0, 0.0, 0.0), r=(0.0, 0.0, 0.0), q=1.0):
    return PoseDelta(tuple(t), tuple(r), q)


def run(check, commanded, measured, n):
    return [check.update(commanded, measured) for _ in range(n)]


def test_agreeing_motion_is_ok():
    v = run(MotionCheck(), pd((0.5, 0.0, 2.0)), pd((0.55, 0.05, 1.9)), 10)
    assert all(x.status is MotionStatus.OK for x in v)
    assert abs(v[-1].error_t_mm[2] - 0.5) < 1e-9  # E = R − F summed over the 5-frame window


def test_insertion_that_does_not_reach_the_tip_is_looping_after_the_trip_count():
    v = run(MotionCheck(), pd((0.0, 0.0, 2.0)), pd((0.0, 0.0, 0.1)), 6)
    statuses = [x.status for x in v]
    assert statuses[0] is MotionStatus.OK  # one disagreeing frame is not yet a fault
    assert MotionStatus.LOOPING in statuses
    first = statuses.index(MotionStatus.LOOPING)
    assert v[first].consecutive == 3 and v[-1].fault


def test_bending_that_does_not_happen_is_slip():
    v = run(MotionCheck(), pd(r=(0.02, 0.0, 0.0)), pd(r=(0.001, 0.0, 0.0)), 6)
    assert v[-1].status is MotionStatus.SLIP and v[-1].ratio < 0.3


def test_motion_in_another_direction_is_contact():
    v = run(MotionCheck(), pd((2.0, 0.0, 0.0)), pd((0.0, 2.0, 0.0)), 6)
    assert v[-1].status is MotionStatus.CONTACT


def test_poor_measurements_are_not_judged_and_agreement_resets_the_count():
    check = MotionCheck(MotionCheckConfig(window=1))
    assert check.update(pd((0, 0, 2.0)), pd(q=0.1)).status is MotionStatus.UNKNOWN
    check.update(pd((0, 0, 2.0)), pd((0, 0, 0.0)))
    check.update(pd((0, 0, 2.0)), pd((0, 0, 0.0)))
    assert check.update(pd((0, 0, 2.0)), pd((0, 0, 2.0))).consecutive == 0
    assert check.update(pd((0, 0, 2.0)), pd((0, 0, 0.0))).status is MotionStatus.OK
