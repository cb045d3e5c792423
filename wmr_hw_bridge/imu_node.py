"""`imu_driver` node: the WitMotion HWT901B on the ROS graph (interfaces.md, docs/imu.md).

Publishes `imu/data` (sensor_msgs/Imu in `frame_id`, default `imu_link`, orientation in ENU when
`publish_orientation`) and `diagnostics`. Everything the device needs (frames, scaling, baud scan,
reconnect, the configuration sequence, mounting) is wit_driver.WitImuDriver's, over a non-blocking
link.SerialPort; this module wires parameters, a steady-clock poll timer and the messages to it. The
executor is never blocked: the port is polled at twice the device's output rate (at least 50 Hz) and
nothing here waits for the device.

Stamps: each sample is stamped with the node clock when the poll that completed it ran (the arrival
of its last frame, within one poll period); samples completed by the same poll share the stamp.
"""
from __future__ import annotations

import dataclasses
import math
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, qos_profile_sensor_data
from sensor_msgs.msg import Imu

from wmr_common import diagnostics
from wmr_common.config import config_file, ros_parameters
from wmr_common.health import Level
from wmr_common.node_runtime import run_nodes
from wmr_common.ros_params import declare, declare_number, on_parameter_change

from .imu_mounting import Mounting
from .link import SerialPort
from .wit_commands import BAUD_CODES, DeviceConfiguration
from .wit_driver import DriverSettings, LinkPhase, OrientationSource, PlausibilityLimits, WitImuDriver
from .wit_protocol import ALL_CONTENT, OutputContent, content_from_names, content_names

COVARIANCE_DESCRIPTIONS = {
    'orientation_covariance_diagonal': 'variances, rad², roll pitch yaw (when publish_orientation)',
    'angular_velocity_covariance_diagonal': 'variances, (rad/s)², x y z',
    'linear_acceleration_covariance_diagonal': 'variances, (m/s²)², x y z',
}
PLAUSIBILITY_DESCRIPTIONS = {   # a sample beyond these is dropped and counted (docs/imu.md, Plausibility)
    'max_angular_rate_rad_s': 'largest plausible |angular rate| per axis [rad/s]',
    'max_acceleration_m_s2': 'largest plausible |specific force| per axis [m/s²]',
    'max_angular_acceleration_rad_s2': 'largest plausible change of the angular rate [rad/s²]',
    'max_acceleration_step_m_s2': 'largest plausible change of the acceleration between samples [m/s²]',
}
MIN_POLL_HZ = 50.0
DIAGNOSTICS_PERIOD_S = 1.0
NO_ORIENTATION = [-1.0] + [0.0] * 8   # sensor_msgs/Imu: element 0 = -1 means "no orientation estimate"


def covariance_from_variances(name: str, values) -> list[float]:
    """The 3×3 row-major covariance of a 3-value diagonal (x, y, z or roll, pitch, yaw)."""
    values = list(values) if values is not None else []
    if len(values) != 3 or any(isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v)
                               or v < 0 for v in values):
        raise ValueError(f'{name} must be 3 finite numbers >= 0, got {values!r}')
    return [float(values[0]), 0.0, 0.0, 0.0, float(values[1]), 0.0, 0.0, 0.0, float(values[2])]


def _number(name: str, value, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
            or (positive and value <= 0):
        raise ValueError(f'{name} must be a finite number{" > 0" if positive else ""}, got {value!r}')
    return float(value)


def _choice(name: str, value, choices: tuple[str, ...]) -> str:
    if value not in choices:
        raise ValueError(f'{name} must be one of {", ".join(choices)}, got {value!r}')
    return value


def _frame_id(value) -> str:
    if not isinstance(value, str) or not value:
        raise ValueError(f'frame_id must be a non-empty string, got {value!r}')
    return value


class ImuDriverNode(Node):
    """Thin adapter from the serial port and ROS to WitImuDriver."""

    def __init__(self, **node_kwargs) -> None:
        super().__init__('imu_driver', **node_kwargs)
        defaults = ros_parameters(config_file('imu.yaml'))   # the one place the defaults live
        device = declare(self, 'device', defaults['device'], 'serial device; a stable /dev/serial/by-id/... path')
        baud = declare(self, 'baud', defaults['baud'],
                       f'line rate tried first, and set on the device when configuring: {sorted(BAUD_CODES)}')
        scan_bauds = self.declare_parameter('scan_bauds', defaults['scan_bauds'], ParameterDescriptor(
            description='tried in turn when `baud` gives no valid frame; [<baud>] turns the scan off')).value
        scan_timeout_s = _number('scan_timeout_s', declare_number(
            self, 'scan_timeout_s', defaults['scan_timeout_s'], 'wait per baud tried; a silence this long drops the lock [s]'),
            positive=True)
        frame_id = _frame_id(declare(self, 'frame_id', defaults['frame_id'], 'header.frame_id of imu/data'))
        publish_orientation = declare(self, 'publish_orientation', defaults['publish_orientation'],
                                      'publish the device orientation (magnetic interference spoils its yaw)')
        source = _choice('orientation_source', declare(
            self, 'orientation_source', defaults['orientation_source'],
            'from the angle frame (0x53) or the quaternion frame (0x59)'), ('angle', 'quaternion'))
        order = _choice('quaternion_order', declare(
            self, 'quaternion_order', defaults['quaternion_order'], 'meaning of the words Q0..Q3: wxyz | xyzw'),
            ('wxyz', 'xyzw'))
        axes = self.declare_parameter('mounting_axes', defaults['mounting_axes'], ParameterDescriptor(
            description='sensor axis along imu_link x, y, z (e.g. [+x, -y, -z]: upside down)')).value
        yaw_offset_rad = _number('yaw_offset_rad', declare_number(
            self, 'yaw_offset_rad', defaults['yaw_offset_rad'], "ENU heading of the device's yaw zero [rad]"))
        configure = declare(self, 'configure_on_start', defaults['configure_on_start'],
                            'write output_rate_hz, output_content and baud to the device (unlock/save) once')
        output_rate_hz = _number('output_rate_hz', declare_number(
            self, 'output_rate_hz', defaults['output_rate_hz'], "the device's output rate [Hz] (written when configuring)"),
            positive=True)
        content_description = f'frames per cycle (written when configuring): {content_names(ALL_CONTENT)}'
        content = content_from_names(self.declare_parameter(
            'output_content', defaults['output_content'], ParameterDescriptor(description=content_description)).value)
        plausibility = PlausibilityLimits(**{name: _number(name, declare_number(self, name, defaults[name], description),
                                                           positive=True)
                                             for name, description in PLAUSIBILITY_DESCRIPTIONS.items()})
        covariances = {name: covariance_from_variances(name, declare_number(self, name, defaults[name], description))
                       for name, description in COVARIANCE_DESCRIPTIONS.items()}
        if self.get_parameter('use_sim_time').value:
            raise ValueError('imu_driver stamps samples with their arrival on the host clock: '
                             'use_sim_time must be false')
        if scan_timeout_s < 2.0 / output_rate_hz:
            raise ValueError(f'scan_timeout_s {scan_timeout_s} s is shorter than two output periods at '
                             f'{output_rate_hz} Hz: the lock would drop between cycles')
        settings = DriverSettings(
            baud=baud, scan_bauds=tuple(scan_bauds), scan_timeout_s=scan_timeout_s,
            orientation_source=OrientationSource[source.upper()] if publish_orientation else None,
            quaternion_scalar_first=order == 'wxyz', mounting=Mounting(axes, yaw_offset_rad),
            configuration=DeviceConfiguration(output_rate_hz, content, baud) if configure else None,
            plausibility=plausibility)
        missing = OutputContent(int(settings.required_content) & ~int(content))
        if missing:
            raise ValueError(f'output_content {content_names(content)} lacks {content_names(missing)}, '
                             'which every imu/data sample needs')
        self.port = SerialPort(device, settings.baud)
        self.driver = WitImuDriver(self.port, settings)
        on_parameter_change(self, self._validate_change)
        self.add_post_set_parameters_callback(self._apply_change)

        self.imu_msg = Imu()
        self.imu_msg.header.frame_id = frame_id
        self.publish_orientation = publish_orientation
        self._set_covariances(covariances)
        self._reported: tuple[Level, LinkPhase] | None = None
        self._rate_base: tuple[float, int, int] | None = None   # (time, samples, frames) of the last report
        self._rates = (0.0, 0.0)
        self.imu_pub = self.create_publisher(Imu, 'imu/data', qos_profile_sensor_data)
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, 'diagnostics', QoSProfile(depth=10))
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(1.0 / max(MIN_POLL_HZ, 2.0 * output_rate_hz), self._poll, clock=steady)
        self.create_timer(DIAGNOSTICS_PERIOD_S, self._publish_diagnostics, clock=steady)

    # --- parameters ---------------------------------------------------------------------------

    def _validate_change(self, changes: dict) -> None:
        for name, value in changes.items():
            if name in COVARIANCE_DESCRIPTIONS:
                covariance_from_variances(name, value)
            elif name == 'use_sim_time':
                if value:
                    raise ValueError('imu_driver must not use sim time: it stamps samples on the host clock')
            else:
                raise ValueError(f'{name} is fixed at start-up; restart imu_driver to change it')

    def _apply_change(self, parameters: list[Parameter]) -> None:
        changed = {p.name: covariance_from_variances(p.name, p.value)
                   for p in parameters if p.name in COVARIANCE_DESCRIPTIONS}
        if changed:
            self._set_covariances(changed)

    def _set_covariances(self, covariances: dict[str, list[float]]) -> None:
        msg = self.imu_msg
        if 'orientation_covariance_diagonal' in covariances:
            msg.orientation_covariance = (covariances['orientation_covariance_diagonal'] if self.publish_orientation
                                          else NO_ORIENTATION)
        if 'angular_velocity_covariance_diagonal' in covariances:
            msg.angular_velocity_covariance = covariances['angular_velocity_covariance_diagonal']
        if 'linear_acceleration_covariance_diagonal' in covariances:
            msg.linear_acceleration_covariance = covariances['linear_acceleration_covariance_diagonal']

    # --- the device ---------------------------------------------------------------------------

    def _poll(self) -> None:
        try:
            self._service_device()
        except RuntimeError:   # rclpy's RCLError, e.g. "publisher's context is invalid"
            if self.context.ok():
                raise
            # SIGINT/SIGTERM shut the context down during this callback: its publishers are gone

    def _service_device(self) -> None:
        """Poll the driver, publish what it completed; report at once when the health changes."""
        was = self.driver.phase
        samples = self.driver.poll()
        phase = self.driver.phase
        if phase is not was:
            self._log_phase(phase)
        if samples:
            msg = self.imu_msg
            msg.header.stamp = self.get_clock().now().to_msg()
            for sample in samples:
                a, w = msg.linear_acceleration, msg.angular_velocity
                a.x, a.y, a.z = sample.linear_acceleration_m_s2
                w.x, w.y, w.z = sample.angular_velocity_rad_s
                if sample.orientation_xyzw is not None:
                    q = msg.orientation
                    q.x, q.y, q.z, q.w = sample.orientation_xyzw
                self.imu_pub.publish(msg)
        if (self.driver.health(time.monotonic())[0], phase) != self._reported:
            self._publish_diagnostics()

    def _log_phase(self, phase: LinkPhase) -> None:
        logger, port = self.get_logger(), self.port
        if phase is LinkPhase.STREAMING:
            logger.info(f'IMU streaming at {port.baud} baud on {port.device}')
        elif phase is LinkPhase.SEARCHING:
            logger.info(f'connected to {port.device}; looking for frames at {port.baud} baud')
        else:
            logger.warning(f'IMU link lost ({port.state().reason}); imu/data stops')

    # --- diagnostics --------------------------------------------------------------------------

    def diagnostics_status(self) -> DiagnosticStatus:
        """Link, baud, device facts and every counter of the port, parser and assembler."""
        now = time.monotonic()
        level, message = self.driver.health(now)
        port, status = self.port.state(), self.driver.status()
        if not port.connected:
            message = f'{message}: {port.reason}'
        counters = status.parser
        if self._rate_base is not None and now > self._rate_base[0]:
            then, samples, frames = self._rate_base
            self._rates = ((status.samples - samples) / (now - then), (counters.frames - frames) / (now - then))
        self._rate_base = (now, status.samples, counters.frames)
        observed = status.observed_content
        values = {'device': port.device, 'connected': port.connected, 'link_reason': port.reason,
                  'connects': port.connects, 'disconnects': port.disconnects, 'open_failures': port.open_failures,
                  'tx_bytes': port.tx_bytes, 'tx_dropped': port.tx_dropped,
                  'phase': status.phase.value, 'baud': status.baud,
                  'detected_baud': status.detected_baud if status.detected_baud is not None else 'none',
                  'baud_switches': status.baud_switches, 'lock_losses': status.lock_losses,
                  'sample_rate_hz': f'{self._rates[0]:.1f}', 'frame_rate_hz': f'{self._rates[1]:.1f}',
                  'samples': status.samples, 'incomplete_cycles': status.incomplete_cycles,
                  'rejected_samples': status.rejected_samples, 'last_rejection': status.last_rejection}
        values.update({f'rx_{name}': value for name, value in dataclasses.asdict(counters).items()})
        values.update({
            'observed_content': ' '.join(content_names(observed)) if observed is not None else 'none',
            'configuration': status.configuration.value,
            'firmware_version': status.firmware_version if status.firmware_version is not None else 'unknown',
            'temperature_c': f'{status.temperature_c:.2f}' if status.temperature_c is not None else 'unknown'})
        if status.magnetic_field is not None:
            field = status.magnetic_field
            values['magnetic_field_counts'] = f'{field.x} {field.y} {field.z}'
        if status.chip_time is not None:
            t = status.chip_time
            values['chip_time'] = (f'{t.year:04d}-{t.month:02d}-{t.day:02d} '
                                   f'{t.hour:02d}:{t.minute:02d}:{t.second:02d}.{t.millisecond:03d}')
        if status.orientation_disagreement_rad is not None:
            values['angle_vs_quaternion_rad'] = f'{status.orientation_disagreement_rad:.4f}'
        self._reported = (level, status.phase)
        return diagnostics.status(level, 'imu_driver', message, f'HWT901B at {port.device}', values)

    def _publish_diagnostics(self) -> None:
        diagnostics.publish(self.diagnostics_pub, self.get_clock().now().to_msg(), self.diagnostics_status())

    def destroy_node(self) -> None:
        self.port.close()
        super().destroy_node()


def main(args=None) -> None:
    sys.exit(run_nodes(lambda: [ImuDriverNode()], args))


if __name__ == '__main__':
    main()
