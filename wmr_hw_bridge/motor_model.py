"""Steady-state DC gearmotor model that turns a wheel-torque command into a PWM duty (duty mode).

A board without a current loop (the BTS7960 is a plain PWM H-bridge, docs/controllers.md §14 risk 3) gets
duty commands. For armature resistance R, motor torque constant k_t, back-EMF constant k_e and gear
ratio G (motor turns per wheel turn), a wheel torque τ at wheel rate ω needs the motor current
I = τ/(k_t·G) and the terminal voltage

    V = R·τ/(k_t·G) + k_e·G·ω,        duty = V / V_bus, clipped to [-1, 1].

Armature inductance (electrical time constant L/R ≪ the control period), gearbox friction and
efficiency are neglected, and PWM averaging is assumed linear. When the duty clips, the model also
reports the wheel torque the clipped duty gives, so the caller can publish what is really applied.
docs/protocol.md §6 gives example parameters for a BTS7960 and a 30:1 gearmotor.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Mapping

from wmr_common.config import config_file, ros_parameters
from wmr_common.parameters import FLOAT, Param, check_fields


MOTOR_PARAMETERS = tuple(p.prefixed('motor.') for p in (
    Param('resistance_ohm', FLOAT, 0.9, 'R, armature resistance', 'Ω', gt=0),
    Param('torque_constant_nm_per_a', FLOAT, 0.035, 'k_t at the motor shaft', 'N·m/A', gt=0),
    Param('back_emf_v_s_per_rad', FLOAT, 0.035, 'k_e at the motor shaft', 'V·s/rad', gt=0),
    Param('gear_ratio', FLOAT, 30.0, 'G, motor revolutions per wheel revolution', gt=0),
))
"""The drive's constants (docs/protocol.md §7.1); config/motor.yaml holds the same values (a test checks)."""


@dataclass(frozen=True)
class MotorParams:
    """Electrical and gear constants of one drive (both wheels use the same); SI units."""

    resistance_ohm: float            # R, armature (terminal-to-terminal) resistance
    torque_constant_nm_per_a: float  # k_t, at the motor shaft
    back_emf_v_s_per_rad: float      # k_e, at the motor shaft (equals k_t in SI for an ideal motor)
    gear_ratio: float                # G, motor revolutions per wheel revolution

    def __post_init__(self) -> None:
        check_fields(self, MOTOR_PARAMETERS, 'motor.')


MOTOR_PARAM_NAMES = tuple(f.name for f in dataclasses.fields(MotorParams))


def motor_params_from_mapping(values: Mapping[str, Any]) -> MotorParams:
    """Build MotorParams from a `motor:` parameter mapping; unknown or missing keys are errors."""
    unknown = sorted(set(values) - set(MOTOR_PARAM_NAMES))
    missing = sorted(set(MOTOR_PARAM_NAMES) - set(values))
    if unknown or missing:
        raise ValueError(f'motor parameters: unknown {unknown}, missing {missing}')
    return MotorParams(**{name: values[name] for name in MOTOR_PARAM_NAMES})


@dataclass(frozen=True)
class DutyCommand:
    """The duty for one wheel and whether it had to be clipped to reach [-1, 1]."""

    duty: float             # in [-1, 1], what to send
    requested_duty: float   # V / V_bus before clipping
    clipped: bool
    wheel_torque_nm: float  # the torque this duty gives per the model (= the request if not clipped)


def _finite(name: str, value: float) -> float:
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f'{name} must be finite, got {value!r}')
    return value


def motor_voltage_v(params: MotorParams, wheel_torque_nm: float, wheel_rate_rad_s: float) -> float:
    """V = R·τ/(k_t·G) + k_e·G·ω: the terminal voltage giving wheel torque τ at wheel rate ω."""
    torque = _finite('wheel_torque_nm', wheel_torque_nm)
    rate = _finite('wheel_rate_rad_s', wheel_rate_rad_s)
    gear = params.gear_ratio
    return (params.resistance_ohm * torque / (params.torque_constant_nm_per_a * gear)
            + params.back_emf_v_s_per_rad * gear * rate)


def wheel_torque_nm(params: MotorParams, voltage_v: float, wheel_rate_rad_s: float) -> float:
    """Inverse of motor_voltage_v: τ = k_t·G·(V - k_e·G·ω)/R."""
    voltage = _finite('voltage_v', voltage_v)
    rate = _finite('wheel_rate_rad_s', wheel_rate_rad_s)
    gear = params.gear_ratio
    return (params.torque_constant_nm_per_a * gear
            * (voltage - params.back_emf_v_s_per_rad * gear * rate) / params.resistance_ohm)


def wheel_torque_from_current_nm(params: MotorParams, current_a: float) -> float:
    """τ = k_t·G·I: the wheel torque a measured motor current makes (e.g. TELEMETRY currents)."""
    return params.torque_constant_nm_per_a * params.gear_ratio * _finite('current_a', current_a)


def duty_for_torque(params: MotorParams, wheel_torque_nm_request: float, wheel_rate_rad_s: float,
                    bus_voltage_v: float, back_emf_share: float = 1.0) -> DutyCommand:
    """The PWM duty that makes the requested wheel torque at the present wheel rate and bus voltage.

    `back_emf_share` in [0, 1] is the part of the back-EMF k_e·G·ω the duty compensates (the
    feed-forward): 1 is the full model; the bridge lowers it for small requests and sets it to 0 for
    zero torque, so a zero request is duty 0 whatever the measured rate (docs/hw_bridge.md, duty mode).
    `wheel_torque_nm` is then what the duty really gives per the model.
    """
    bus = _finite('bus_voltage_v', bus_voltage_v)
    if bus <= 0:
        raise ValueError(f'bus_voltage_v must be > 0 to compute a duty, got {bus!r}')
    share = _finite('back_emf_share', back_emf_share)
    if not 0.0 <= share <= 1.0:
        raise ValueError(f'back_emf_share must be in [0, 1], got {share!r}')
    torque_request = _finite('wheel_torque_nm', wheel_torque_nm_request)
    rate = _finite('wheel_rate_rad_s', wheel_rate_rad_s)
    requested = motor_voltage_v(params, torque_request, share * rate) / bus
    duty = min(1.0, max(-1.0, requested))
    clipped = duty != requested
    exact = not clipped and share == 1.0
    torque = torque_request if exact else wheel_torque_nm(params, duty * bus, rate)
    return DutyCommand(duty, requested, clipped, torque)


DRIVE_LIMIT_PARAMETERS = tuple(p.prefixed('drive_limits.') for p in (
    Param('bus_voltage_min_v', FLOAT, 18.0, 'a 24 V pack below this is empty or the reading is broken', 'V', gt=0,
          le=100.0),
    Param('bus_voltage_max_v', FLOAT, 30.0, "above the BTS7960's 27.5 V rating plus margin: not a real reading", 'V',
          gt=0, le=100.0),
    Param('max_wheel_rate_rad_s', FLOAT, 40.0, 'a faster wheel-rate reading is a glitch (no-load 28.6 rad/s at 30 V)',
          'rad/s', gt=0, le=1000.0),
))
"""What a plausible TELEMETRY says (config/motor.yaml `drive_limits`); a test checks the file agrees."""


@dataclass(frozen=True)
class DriveLimits:
    """What a plausible TELEMETRY can say about the drive (config/motor.yaml `drive_limits`): a bus
    voltage outside [min, max] or a wheel rate beyond the maximum is a glitch or a fault, never used."""

    bus_voltage_min_v: float
    bus_voltage_max_v: float
    max_wheel_rate_rad_s: float

    def __post_init__(self) -> None:
        check_fields(self, DRIVE_LIMIT_PARAMETERS, 'drive_limits.')
        if self.bus_voltage_min_v >= self.bus_voltage_max_v:
            raise ValueError(f'drive_limits.bus_voltage_min_v {self.bus_voltage_min_v:g} must be below '
                             f'bus_voltage_max_v {self.bus_voltage_max_v:g}')

    def problem(self, left_rate_rad_s: float, right_rate_rad_s: float, bus_voltage_v: float) -> str:
        """Why these measurements are implausible, or '' if they are not."""
        if not self.bus_voltage_min_v <= bus_voltage_v <= self.bus_voltage_max_v:
            return (f'bus voltage {bus_voltage_v:g} V outside [{self.bus_voltage_min_v:g}, '
                    f'{self.bus_voltage_max_v:g}] V')
        for side, rate in (('left', left_rate_rad_s), ('right', right_rate_rad_s)):
            if not abs(rate) <= self.max_wheel_rate_rad_s:
                return f'{side} wheel rate {rate:g} rad/s beyond {self.max_wheel_rate_rad_s:g} rad/s'
        return ''


DRIVE_LIMIT_NAMES = tuple(f.name for f in dataclasses.fields(DriveLimits))


def drive_limits_from_mapping(values: Mapping[str, Any]) -> DriveLimits:
    """Build DriveLimits from a `drive_limits:` parameter mapping; unknown or missing keys are errors."""
    unknown = sorted(set(values) - set(DRIVE_LIMIT_NAMES))
    missing = sorted(set(DRIVE_LIMIT_NAMES) - set(values))
    if unknown or missing:
        raise ValueError(f'drive_limits parameters: unknown {unknown}, missing {missing}')
    return DriveLimits(**{name: values[name] for name in DRIVE_LIMIT_NAMES})


def load_motor_params() -> MotorParams:
    """The drive's constants from the package's config/motor.yaml."""
    return motor_params_from_mapping(ros_parameters(config_file('motor.yaml'))['motor'])


def load_drive_limits() -> DriveLimits:
    """The plausible ranges of the drive's measurements from the package's config/motor.yaml."""
    return drive_limits_from_mapping(ros_parameters(config_file('motor.yaml'))['drive_limits'])
