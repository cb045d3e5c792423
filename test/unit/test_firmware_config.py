"""The firmware's robot constants (and bus-voltage limits) come from config/robot.yaml and config/motor.yaml only: the header
the build generates carries exactly the values the Python side loads, and a bad value stops the build."""
import re
import subprocess
import sys

from firmware_support import FIRMWARE, REPO

from wmr_control.model import load_robot_params, wheel_acceleration_per_torque
from wmr_hw_bridge.motor_model import load_drive_limits, load_motor_params

GENERATOR = FIRMWARE / 'tools' / 'gen_robot_config.py'
CONFIG = [str(REPO / 'config' / 'robot.yaml'), str(REPO / 'config' / 'motor.yaml')]


def test_the_generated_header_carries_the_yaml_values(tmp_path):
    header = tmp_path / 'wmr_robot_config.h'
    subprocess.run([sys.executable, str(GENERATOR), *CONFIG, str(header)], check=True)
    values = {name: float(value) for name, value in re.findall(r'#define (WMR_\w+) ([0-9.e+-]+)f', header.read_text())}
    robot, motor, limits = load_robot_params(), load_motor_params(), load_drive_limits()
    own, other = wheel_acceleration_per_torque(robot)
    assert values == {
        'WMR_ENCODER_TICKS_PER_REV': robot.encoder_ticks_per_rev, 'WMR_TORQUE_LIMIT_NM': robot.torque_limit_nm,
        'WMR_MOTOR_RESISTANCE_OHM': motor.resistance_ohm,
        'WMR_MOTOR_TORQUE_CONSTANT_NM_PER_A': motor.torque_constant_nm_per_a,
        'WMR_MOTOR_BACK_EMF_V_S_PER_RAD': motor.back_emf_v_s_per_rad, 'WMR_MOTOR_GEAR_RATIO': motor.gear_ratio,
        'WMR_BUS_VOLTAGE_MIN_V': limits.bus_voltage_min_v, 'WMR_BUS_VOLTAGE_MAX_V': limits.bus_voltage_max_v,
        'WMR_WHEEL_ACCEL_OWN_RAD_S2_PER_NM': own, 'WMR_WHEEL_ACCEL_OTHER_RAD_S2_PER_NM': other}
    # and none of them is typed into the image's sources
    assert not re.search(r'\b(1200|2\.5|0\.9|0\.035|30\.0|18\.0)f?\b', (FIRMWARE / 'bsp' / 'main.c').read_text())


def test_a_bad_value_stops_the_build(tmp_path):
    motor = tmp_path / 'motor.yaml'
    motor.write_text((REPO / 'config' / 'motor.yaml').read_text().replace('gear_ratio: 30.0', 'gear_ratio: -30.0'))
    result = subprocess.run([sys.executable, str(GENERATOR), CONFIG[0], str(motor), str(tmp_path / 'h.h')],
                            capture_output=True, text=True)
    assert result.returncode == 2 and 'motor.gear_ratio must be > 0' in result.stderr
