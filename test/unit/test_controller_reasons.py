"""controller_node.reason_kind: the condition a zero-torque reason names, so that diagnostics go out at once
when it changes and not at every step of a countdown or a growing age (docs/controller.md)."""
from wmr_control.controller_node import reason_kind


def test_a_countdown_or_a_growing_age_is_one_condition():
    assert reason_kind('trajectory starts in 0.700 s') == reason_kind('trajectory starts in 0.005 s')
    assert reason_kind('odometry is 0.105 s old (timeout 0.1 s)') == reason_kind('odometry is 2.000 s old (timeout 0.1 s)')
    assert reason_kind('measured state not finite: (nan, 1.5, -2e-05)') == reason_kind('measured state not finite: (nan, 3, 4)')


def test_different_conditions_stay_apart():
    kinds = {reason_kind(r) for r in ('', 'e-stop active', 'odometry is 0.2 s old (timeout 0.1 s)',
                                      'IMU is 0.2 s old (timeout 0.1 s)', 'IMU is never received (timeout 0.1 s)',
                                      'trajectory starts in 0.5 s', 'tracking error 6.002 m beyond 6.000 m')}
    assert len(kinds) == 7
