"""imu_driver against an emulated HWT901B on a real pseudo-terminal, with real rclpy pub/sub: Imu
messages in imu_link/ENU with the device's values, unplug/replug, the baud scan, the unlock/write/save
configuration (the bytes arrive and are acted on), parameters.

The baud mismatch is emulated through the pty's termios speed: pyserial sets the speed on the slave,
and tcgetattr on the master returns the slave's settings, so the emulator knows the host's baud. While
it differs from the emulator's own, the emulator writes random bytes instead of frames and ignores
what the host sends, as a UART at the wrong rate would.
"""
from __future__ import annotations

import math
import os
import re
import subprocess
import sys
from contextlib import contextmanager
from pathlib import Path
from types import SimpleNamespace

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Imu
from support import ros_executor, spin_until

from wmr_control.geometry import quaternion_to_yaw, yaw_to_quaternion
from wmr_hw_bridge.imu_mounting import quaternion_from_euler, rotation_angle_between
from wmr_hw_bridge.imu_node import ImuDriverNode
from wmr_hw_bridge.wit_driver import ConfigurationPhase
from wmr_hw_bridge.wit_protocol import (
    Acceleration,
    AngularVelocity,
    OutputContent,
    WitParser,
    decode_frame,
    encode_reading,
)
from wmr_sim_stub.emulated_imu import EmulatedImu

pytestmark = pytest.mark.integration
REPO = Path(__file__).resolve().parents[2]
G = 9.80665
class Probe(Node):
    """The rest of the graph: records imu/data and diagnostics."""

    def __init__(self, context, namespace: str) -> None:
        super().__init__('probe', context=context, namespace=namespace)
        self.imu: list[Imu] = []
        self.diagnostics = []
        self.create_subscription(Imu, 'imu/data', self.imu.append,
                                 QoSProfile(depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT))
        self.create_subscription(DiagnosticArray, 'diagnostics', lambda m: self.diagnostics.append(m.status[0]),
                                 QoSProfile(depth=100))

    def diagnostic(self, key: str) -> str:
        return {kv.key: kv.value for kv in self.diagnostics[-1].values}[key]


@contextmanager
def rig(tmp_path, emulator_options=None, **params):
    imu = EmulatedImu(tmp_path / 'usb-1a86_USB_Serial-if00-port0', **(emulator_options or {}))
    try:
        with ros_executor() as executor:
            namespace = '/imu_test_' + re.sub(r'\W', '_', f'{os.getpid()}_{tmp_path.name}')   # off other runs' graphs
            probe = Probe(executor.context, namespace)
            overrides = [Parameter(k, value=v) for k, v in {'device': str(imu.link), **params}.items()]
            driver = ImuDriverNode(context=executor.context, namespace=namespace, parameter_overrides=overrides)
            executor.add_node(probe)
            executor.add_node(driver)
            yield SimpleNamespace(executor=executor, imu=imu, driver=driver, probe=probe)
    finally:
        imu.stop()


def decoded(reading):
    """What the host reads back from the device's frame of reading (the values quantised to counts)."""
    return decode_frame(WitParser().feed(encode_reading(reading))[0])


def test_imu_data_carries_the_device_values_in_imu_link_and_enu(tmp_path):
    """A sensor mounted upside down (X forward) on a level robot that faces 1 rad from the reference."""
    with rig(tmp_path, publish_orientation=True, mounting_axes=['+x', '-y', '-z'],
             angular_velocity_covariance_diagonal=[1e-6, 2e-6, 3e-6]) as r:
        r.imu.acceleration_m_s2 = (0.5, -0.25, -G)          # sensor z points down: gravity reads -1 g
        r.imu.angular_velocity_rad_s = (0.01, -0.02, -0.75)  # the robot turns left: the sensor's z sees -
        r.imu.angles_rad = (-math.pi, 0.0, 1.0)          # Rz(1)·Rx(π): upside down, facing 1 rad
        start_ns = r.driver.get_clock().now().nanoseconds
        assert spin_until(r.executor, lambda: len(r.probe.imu) >= 10, timeout_s=10)
        msg = r.probe.imu[-1]
        assert msg.header.frame_id == 'imu_link'
        accel = decoded(Acceleration(0.5, -0.25, -G, 31.5))
        assert (msg.linear_acceleration.x, msg.linear_acceleration.y, msg.linear_acceleration.z) == \
            (accel.x_m_s2, -accel.y_m_s2, -accel.z_m_s2)
        assert msg.linear_acceleration.z == pytest.approx(G, abs=0.005)
        rate = decoded(AngularVelocity(0.01, -0.02, -0.75))
        assert (msg.angular_velocity.x, msg.angular_velocity.y, msg.angular_velocity.z) == \
            (rate.x_rad_s, -rate.y_rad_s, -rate.z_rad_s)
        assert msg.angular_velocity.z == pytest.approx(0.75, abs=1e-3)
        q = msg.orientation
        assert rotation_angle_between((q.x, q.y, q.z, q.w), yaw_to_quaternion(1.0)) == pytest.approx(0.0, abs=1e-4)
        assert quaternion_to_yaw(q.x, q.y, q.z, q.w) == pytest.approx(1.0, abs=1e-4)
        assert list(msg.orientation_covariance) == [7.6e-7, 0, 0, 0, 7.6e-7, 0, 0, 0, 3.0e-4]
        assert list(msg.angular_velocity_covariance) == [1e-6, 0, 0, 0, 2e-6, 0, 0, 0, 3e-6]
        stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in r.probe.imu]
        assert stamps == sorted(stamps) and stamps[0] >= start_ns
        assert stamps[-1] <= r.driver.get_clock().now().nanoseconds


def test_without_orientation_the_covariance_says_so_and_diagnostics_report_the_device(tmp_path):
    with rig(tmp_path) as r:
        assert spin_until(r.executor, lambda: len(r.probe.imu) >= 5 and r.probe.diagnostics
                          and r.probe.diagnostic('observed_content') != 'none', timeout_s=10)   # the 1 s report
        msg = r.probe.imu[-1]
        assert msg.orientation_covariance[0] == -1.0
        assert (msg.orientation.x, msg.orientation.y, msg.orientation.z, msg.orientation.w) == (0.0, 0.0, 0.0, 1.0)
        assert msg.linear_acceleration.z == pytest.approx(G, abs=0.005)
        status = r.probe.diagnostics[-1]
        assert (status.level, status.name, status.message) == (b'\x00', 'imu_driver', 'streaming at 115200 baud')
        assert r.probe.diagnostic('firmware_version') == str(0x4A2C)
        assert r.probe.diagnostic('temperature_c') == '31.50'
        assert r.probe.diagnostic('detected_baud') == '115200'
        assert r.probe.diagnostic('magnetic_field_counts') == '210 -35 410'
        assert r.probe.diagnostic('observed_content') == 'acceleration angular_velocity angle magnetic_field'
        assert r.probe.diagnostic('rx_checksum_errors') == '0'


def test_unplug_is_reported_and_a_replug_resumes_the_stream(tmp_path):
    with rig(tmp_path) as r:
        assert spin_until(r.executor, lambda: len(r.probe.imu) >= 3, timeout_s=10)
        r.imu.unplug()
        assert spin_until(r.executor, lambda: r.probe.diagnostics and r.probe.diagnostics[-1].level == b'\x02',
                          timeout_s=5)
        errors = [status.message for status in r.probe.diagnostics if status.level == b'\x02']
        assert errors[0].startswith('IMU link is down: read failed')   # reported at once, not at the next second
        spin_until(r.executor, lambda: False, timeout_s=0.3)   # unplugged for a while: opens keep failing
        count = len(r.probe.imu)
        assert r.driver.port.state().open_failures >= 1
        r.imu.replug()
        assert spin_until(r.executor, lambda: len(r.probe.imu) >= count + 5, timeout_s=10)
        state = r.driver.port.state()
        assert state.connects == 2 and state.disconnects == 1
        assert r.driver.driver.status().parser.checksum_errors == 0


def test_the_baud_scan_finds_the_device(tmp_path):
    with rig(tmp_path, {'baud': 230400}, baud=9600, scan_bauds=[9600, 115200, 230400], scan_timeout_s=0.3) as r:
        assert spin_until(r.executor, lambda: len(r.probe.imu) >= 5, timeout_s=10)
        status = r.driver.driver.status()
        assert status.detected_baud == 230400 and status.baud_switches == 2 and r.imu.host_baud == 230400
        assert status.parser.dropped_bytes > 0        # the garbage at 9600 and 115200 was read and refused
        assert r.probe.imu[-1].linear_acceleration.z == pytest.approx(G, abs=0.005)
        assert spin_until(r.executor, lambda: r.probe.diagnostics and r.probe.diagnostics[-1].message.startswith(
            'streaming at 230400 baud, not the configured 9600'), timeout_s=5)


def test_configure_on_start_writes_unlock_content_rate_baud_save_and_the_device_obeys(tmp_path):
    """A factory-fresh device (9600 baud, 10 Hz, acc/gyro/angle/mag) moved to 115200 baud, 50 Hz, quaternion."""
    content = OutputContent.ACCELERATION | OutputContent.ANGULAR_VELOCITY | OutputContent.QUATERNION
    with rig(tmp_path, {'baud': 9600, 'rate_hz': 10.0}, baud=115200, scan_bauds=[115200, 9600], scan_timeout_s=0.5,
             configure_on_start=True, output_rate_hz=50.0,
             output_content=['acceleration', 'angular_velocity', 'quaternion'],
             publish_orientation=True, orientation_source='quaternion') as r:
        assert spin_until(r.executor, lambda: r.driver.driver.status().configuration is ConfigurationPhase.CONFIRMED,
                          timeout_s=15)
        assert r.imu.commands == [(0x69, 0xB588), (0x02, 0x0206), (0x03, 0x08), (0x04, 0x06), (0x69, 0xB588), (0x00, 0)]
        assert r.imu.ignored_writes == 0
        assert r.imu.flash == (content, 50.0, 115200) and r.imu.host_baud == 115200
        count = len(r.probe.imu)
        assert spin_until(r.executor, lambda: len(r.probe.imu) >= count + 5, timeout_s=10)
        q = r.probe.imu[-1].orientation
        assert rotation_angle_between((q.x, q.y, q.z, q.w), quaternion_from_euler(0.02, -0.03, 1.0)) < 1e-3
        assert r.driver.driver.status().observed_content == content


def test_covariances_change_at_run_time_and_the_rest_is_fixed(tmp_path):
    with rig(tmp_path) as r:
        assert spin_until(r.executor, lambda: len(r.probe.imu) >= 1, timeout_s=10)
        ok = r.driver.set_parameters([Parameter('linear_acceleration_covariance_diagonal', value=[0.5, 0.5, 0.25])])
        assert ok[0].successful
        refused = r.driver.set_parameters([Parameter('linear_acceleration_covariance_diagonal', value=[0.5, -1.0, 0.0]),
                                           Parameter('device', value='/dev/ttyUSB9'), Parameter('use_sim_time', value=True)])
        assert [result.successful for result in refused] == [False] * 3
        assert 'fixed at start-up' in refused[1].reason and '>= 0' in refused[0].reason
        count = len(r.probe.imu)
        assert spin_until(r.executor, lambda: len(r.probe.imu) > count + 1, timeout_s=10)
        assert list(r.probe.imu[-1].linear_acceleration_covariance) == [0.5, 0, 0, 0, 0.5, 0, 0, 0, 0.25]


@pytest.mark.parametrize('params, reason', [
    (dict(baud=12345), 'baud 12345 is not one the device has'),
    (dict(mounting_axes=['+x', '+y', '-z']), 'mirror image'),
    (dict(output_content=['acceleration', 'angle']), "lacks ['angular_velocity']"),
    (dict(publish_orientation=True, orientation_source='quaternion'), "lacks ['quaternion']"),
    (dict(configure_on_start=True, baud=9600, output_rate_hz=100.0), 'more than 9600 baud'),
    (dict(output_rate_hz=30.0, configure_on_start=True), 'output rate 30.0 Hz'),
    (dict(use_sim_time=True), 'use_sim_time must be false'),
    (dict(output_rate_hz=1.0), 'shorter than two output periods'),
    (dict(orientation_covariance_diagonal=[1.0, 2.0]), '3 finite numbers'),
])
def test_invalid_parameters_are_refused_at_start_up_with_the_reason(params, reason):
    with ros_executor() as executor:
        overrides = [Parameter(k, value=v) for k, v in params.items()]
        with pytest.raises(ValueError, match=reason.replace('[', r'\[').replace(']', r'\]')):
            ImuDriverNode(context=executor.context, parameter_overrides=overrides)


def test_the_executable_exits_with_the_reason_on_a_bad_parameter():
    result = subprocess.run([sys.executable, '-m', 'wmr_hw_bridge.imu_node', '--ros-args', '-p', 'baud:=12345'],
                            cwd=REPO, capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and 'error: baud 12345 is not one the device has' in result.stderr
