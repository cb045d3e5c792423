"""DC motor model of duty mode: the formula, clipping reported with the torque really given, validation."""
from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wmr_hw_bridge.motor_model import (
    MotorParams,
    duty_for_torque,
    motor_params_from_mapping,
    motor_voltage_v,
    wheel_torque_from_current_nm,
    wheel_torque_nm,
)

# The example of docs/protocol.md §7.1: BTS7960, 24 V brushed motor, 30:1 gearbox.
EXAMPLE = MotorParams(resistance_ohm=0.9, torque_constant_nm_per_a=0.035, back_emf_v_s_per_rad=0.035, gear_ratio=30)


def test_voltage_is_resistive_drop_plus_back_emf():
    params = MotorParams(2.0, 0.05, 0.04, 10)
    # τ = 1 N·m at the wheel: I = 1 / (0.05·10) = 2 A, IR = 4 V; ω = 3 rad/s: k_e·G·ω = 1.2 V
    assert motor_voltage_v(params, 1.0, 3.0) == pytest.approx(5.2, rel=1e-12)
    assert motor_voltage_v(params, -1.0, -3.0) == pytest.approx(-5.2, rel=1e-12)
    assert motor_voltage_v(params, 0.0, 0.0) == 0.0


def test_worked_values_of_the_protocol_doc():
    cruise = duty_for_torque(EXAMPLE, 1.0, 12.5, 24.0)
    assert cruise.duty == pytest.approx(13.98214 / 24, rel=1e-6) and round(cruise.duty, 4) == 0.5826
    assert not cruise.clipped and cruise.wheel_torque_nm == 1.0
    fast = duty_for_torque(EXAMPLE, 2.5, 21.0, 24.0)
    assert fast.clipped and fast.duty == 1.0 and round(fast.requested_duty, 4) == 1.0080
    assert fast.wheel_torque_nm == pytest.approx(2.275, rel=1e-12)
    assert 24.0 / (EXAMPLE.back_emf_v_s_per_rad * EXAMPLE.gear_ratio) * 0.08 == pytest.approx(1.83, abs=0.005)


def test_clipping_is_reported_in_both_directions():
    braking_hard = duty_for_torque(EXAMPLE, -2.5, -22.0, 24.0)
    assert braking_hard.clipped and braking_hard.duty == -1.0 and braking_hard.requested_duty < -1.0
    assert braking_hard.wheel_torque_nm > -2.5  # less torque than asked: the bus cannot give more


def test_zero_torque_at_speed_needs_the_back_emf_duty():
    coasting = duty_for_torque(EXAMPLE, 0.0, 10.0, 21.0)  # k_e·G·ω = 10.5 V of 21 V
    assert coasting.duty == pytest.approx(0.5, rel=1e-12) and not coasting.clipped


@settings(max_examples=100, deadline=None)
@given(st.floats(-3, 3), st.floats(-25, 25), st.floats(6, 30))
def test_duty_inverts_back_to_the_torque(torque, rate, bus):
    command = duty_for_torque(EXAMPLE, torque, rate, bus)
    assert -1.0 <= command.duty <= 1.0
    assert command.clipped == (abs(command.requested_duty) > 1.0)
    assert wheel_torque_nm(EXAMPLE, command.duty * bus, rate) == pytest.approx(command.wheel_torque_nm, abs=1e-9)
    if not command.clipped:
        assert command.wheel_torque_nm == torque
    elif command.duty == 1.0:
        assert command.wheel_torque_nm < torque  # the bus cannot give more
    else:
        assert command.duty == -1.0 and command.wheel_torque_nm > torque


def test_torque_from_current():
    assert wheel_torque_from_current_nm(EXAMPLE, 2.0) == pytest.approx(2.1, rel=1e-12)
    assert wheel_torque_from_current_nm(EXAMPLE, -1.0) == pytest.approx(-1.05, rel=1e-12)


@pytest.mark.parametrize('args, reason', [
    ((1.0, 0.0, 0.0), 'bus_voltage_v'),
    ((1.0, 0.0, -12.0), 'bus_voltage_v'),
    ((1.0, 0.0, math.nan), 'bus_voltage_v'),
    ((math.nan, 0.0, 24.0), 'wheel_torque_nm'),
    ((1.0, math.inf, 24.0), 'wheel_rate_rad_s'),
])
def test_invalid_operating_point_is_refused(args, reason):
    with pytest.raises(ValueError, match=reason):
        duty_for_torque(EXAMPLE, *args)


@pytest.mark.parametrize('field, value', [('resistance_ohm', 0.0), ('torque_constant_nm_per_a', -0.1),
                                          ('back_emf_v_s_per_rad', math.nan), ('gear_ratio', math.inf),
                                          ('gear_ratio', '30'), ('resistance_ohm', True)])
def test_invalid_parameters_are_refused(field, value):
    values = dict(resistance_ohm=0.9, torque_constant_nm_per_a=0.035, back_emf_v_s_per_rad=0.035, gear_ratio=30)
    values[field] = value
    with pytest.raises(ValueError, match=field):
        MotorParams(**values)


def test_params_from_mapping_checks_the_keys():
    values = dict(resistance_ohm=0.9, torque_constant_nm_per_a=0.035, back_emf_v_s_per_rad=0.035, gear_ratio=30)
    assert motor_params_from_mapping(values) == EXAMPLE
    with pytest.raises(ValueError, match='missing'):
        motor_params_from_mapping({k: v for k, v in values.items() if k != 'gear_ratio'})
    with pytest.raises(ValueError, match='unknown'):
        motor_params_from_mapping({**values, 'inductance_h': 1e-3})
