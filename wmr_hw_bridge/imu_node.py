"""`imu_driver` node: the WitMotion HWT901B on the ROS graph (interfaces.md, docs/imu.md).

Publishes `imu/data` (sensor_msgs/Imu in `frame_id`, default `imu_link`, orientation in ENU when
`publish_orientation`) and `diagnostics`. Everything the device needs (frames, scaling, baud scan,
reconnect, the configuration sequence, mounting) is wit_driver.WitImuDriver's, over a non-blocking
link.SerialPort; this module wires parameters, a steady-clock poll timer and the messages to it. The
executor is never blocked: the port is polled at twice the device's output rate (at least 50 Hz) and
nothing here waits for the device.

Stamps: each sample is stamped with the node clock at the moment the device measured it, as well as the
driver can know it: the poll that completed it, less half a poll period (its last frame's mean wait in the
port) and the cycle's transmission time at the baud; samples completed by the same poll one output period
apart (wit_driver.sample_stamps_ns, docs/imu.md "Stamps"). Stamped at the poll, the samples were 5 ms late
against the wheel odometry, which cost the estimator 3-4× its accuracy (docs/estimation.md §6.1).
"""
from __future__ import annotations

import dataclasses
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import QoSProfile, qos_profile_sensor_data
from sensor_msgs.msg import Imu

from wmr_common import diagnostics
from wmr_common.cdr_messages import ImuEncoder
from wmr_common.health import Level
from wmr_common.node_runtime import run_nodes
from wmr_common.parameters import BOOL, FLOAT, FLOAT_LIST, INT, INT_LIST, STR, STR_LIST, Param, Schema
from wmr_common.ros_params import NodeParameters, refuse_sim_time

from .imu_mounting import Mounting
from .link import SerialPort
from .wit_commands import BAUD_CODES, DeviceConfiguration
from .wit_driver import (
    PLAUSIBILITY_PARAMETERS,
    DriverSettings,
    LinkPhase,
    OrientationSource,
    PlausibilityLimits,
    WitImuDriver,
    sample_stamps_ns,
)
from .wit_protocol import ALL_CONTENT, OutputContent, content_from_names, content_names

MIN_POLL_HZ = 50.0
DIAGNOSTICS_PERIOD_S = 1.0
NO_ORIENTATION = [-1.0] + [0.0] * 8   # sensor_msgs/Imu: element 0 = -1 means "no orientation estimate"
AXES = ('+x', '-x', '+y', '-y', '+z', '-z')
COVARIANCES = ('orientation_covariance_diagonal', 'angular_velocity_covariance_diagonal',
               'linear_acceleration_covariance_diagonal')


def covariance_from_variances(values) -> list[float]:
    """The 3×3 row-major covariance of a (validated) 3-value diagonal (x, y, z or roll, pitch, yaw)."""
    return [values[0], 0.0, 0.0, 0.0, values[1], 0.0, 0.0, 0.0, values[2]]


def driver_settings(values: dict) -> DriverSettings:
    """The driver's settings from the parameter values; ValueError with the reason."""
    content = content_from_names(values['output_content'])
    rate_hz, scan_timeout_s = values['output_rate_hz'], values['scan_timeout_s']
    if scan_timeout_s < 2.0 / rate_hz:
        raise ValueError(f'scan_timeout_s {scan_timeout_s} s is shorter than two output periods at '
                         f'{rate_hz} Hz: the lock would drop between cycles')
    source = values['orientation_source']
    settings = DriverSettings(
        baud=values['baud'], scan_bauds=values['scan_bauds'], scan_timeout_s=scan_timeout_s,
        orientation_source=OrientationSource[source.upper()] if values['publish_orientation'] else None,
        quaternion_scalar_first=values['quaternion_order'] == 'wxyz',
        mounting=Mounting(values['mounting_axes'], values['yaw_offset_rad']),
        configuration=DeviceConfiguration(rate_hz, content, values['baud']) if values['configure_on_start'] else None,
        plausibility=PlausibilityLimits(**{p.name: values[p.name] for p in PLAUSIBILITY_PARAMETERS}))
    missing = OutputContent(int(settings.required_content) & ~int(content))
    if missing:
        raise ValueError(f'output_content {content_names(content)} lacks {content_names(missing)}, '
                         'which every imu/data sample needs')
    return settings


PARAMETERS = Schema('imu_driver', (
    Param('device', STR, '/dev/serial/by-id/usb-1a86_USB_Serial-if00-port0', 'serial device (stable path)'),
    Param('baud', INT, 115200, f'line rate tried first; with configure_on_start, the rate the device is moved to: '
          f'one of {", ".join(map(str, sorted(BAUD_CODES)))}', 'baud', ge=1),
    Param('scan_bauds', INT_LIST, (9600, 115200, 230400, 460800, 921600, 57600, 38400, 19200, 4800),
          'tried in turn after baud when no valid frame comes; [<baud>] turns the scan off', 'baud', ge=1),
    Param('scan_timeout_s', FLOAT, 1.0, 'wait at each baud tried; while streaming, a silence this long drops the '
          'lock (at least two output periods)', 's', gt=0, le=10.0),
    Param('frame_id', STR, 'imu_link', 'header.frame_id of imu/data', non_empty=True),
    Param('mounting_axes', STR_LIST, ('+x', '+y', '+z'), 'the sensor axis along imu_link x, y, z (a rotation)',
          length=3, choices=AXES),
    Param('publish_orientation', BOOL, False, "publish the device's orientation (motors and steel spoil its yaw); "
          'when false, orientation_covariance[0] = -1, the sensor_msgs convention for "no estimate"'),
    Param('orientation_source', STR, 'angle', 'angle (frame 0x53) or quaternion (frame 0x59)',
          choices=('angle', 'quaternion')),
    Param('quaternion_order', STR, 'wxyz', 'the meaning of the words Q0..Q3', choices=('wxyz', 'xyzw')),
    Param('yaw_offset_rad', FLOAT, 0.0, "ENU heading (CCW from east) of the device's yaw zero", 'rad'),
    Param('configure_on_start', BOOL, False, 'write output_rate_hz, output_content and baud to the device once'),
    Param('output_rate_hz', FLOAT, 100.0, "the device's output rate (written when configuring): 0.2, 0.5, 1, 2, 5, 10, "
          '20, 50, 100, 125 or 200; the port is polled at twice this, at least 50 Hz', 'Hz', gt=0, le=200.0),
    Param('output_content', STR_LIST, ('acceleration', 'angular_velocity', 'angle'),
          'frames per cycle (written when configuring); must include what a sample needs: acceleration, '
          'angular_velocity, and the orientation source when publishing orientation', choices=tuple(content_names(ALL_CONTENT))),
    *PLAUSIBILITY_PARAMETERS,
    Param('orientation_covariance_diagonal', FLOAT_LIST, (7.6e-7, 7.6e-7, 3.0e-4),
          'variances roll, pitch, yaw (when publish_orientation)', 'rad²', length=3, ge=0, dynamic=True),
    Param('angular_velocity_covariance_diagonal', FLOAT_LIST, (7.6e-7, 7.6e-7, 7.6e-7), 'variances x, y, z',
          '(rad/s)²', length=3, ge=0, dynamic=True),
    Param('linear_acceleration_covariance_diagonal', FLOAT_LIST, (9.6e-3, 9.6e-3, 9.6e-3), 'variances x, y, z',
          '(m/s²)²', length=3, ge=0, dynamic=True),
), checks=(driver_settings,))
"""The imu_driver's parameters (docs/imu.md)."""


class ImuDriverNode(Node):
    """Thin adapter from the serial port and ROS to WitImuDriver."""

    def __init__(self, **node_kwargs) -> None:
        super().__init__('imu_driver', **node_kwargs)
        self.parameters = NodeParameters(self, PARAMETERS, apply=self._apply_change, others=refuse_sim_time(
            'imu_driver stamps samples with their arrival on the host clock'))
        values = self.parameters.values
        settings = driver_settings(values)
        self.port = SerialPort(values['device'], settings.baud)
        self.driver = WitImuDriver(self.port, settings)

        # imu/data is written as bytes in place (wmr_common/cdr_messages.py), cheaper than a message object
        self.imu_encoder = ImuEncoder(values['frame_id'])
        self._orientation_xyzw = (0.0, 0.0, 0.0, 1.0)   # the last orientation the device gave (identity before)
        self.publish_orientation = values['publish_orientation']
        self._set_covariances(values)
        self._reported: tuple[Level, LinkPhase] | None = None
        self._rate_base: tuple[float, int, int] | None = None   # (time, samples, frames) of the last report
        self._rates = (0.0, 0.0)
        self.imu_pub = self.create_publisher(Imu, 'imu/data', qos_profile_sensor_data)
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, 'diagnostics', QoSProfile(depth=10))
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.poll_period_s = 1.0 / max(MIN_POLL_HZ, 2.0 * values['output_rate_hz'])
        self.output_period_s = 1.0 / values['output_rate_hz']
        self._last_stamp_ns: int | None = None
        self.create_timer(self.poll_period_s, self._poll, clock=steady)
        self.create_timer(DIAGNOSTICS_PERIOD_S, self._publish_diagnostics, clock=steady)

    # --- parameters ---------------------------------------------------------------------------

    def _apply_change(self, values: dict, changed: set) -> None:
        self._set_covariances(values)

    def _set_covariances(self, values: dict) -> None:
        self.imu_encoder.set_covariances(
            covariance_from_variances(values['orientation_covariance_diagonal']) if self.publish_orientation
            else NO_ORIENTATION, covariance_from_variances(values['angular_velocity_covariance_diagonal']),
            covariance_from_variances(values['linear_acceleration_covariance_diagonal']))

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
            stamps = sample_stamps_ns(self.get_clock().now().nanoseconds, len(samples), self.poll_period_s,
                                      len(self.driver.settings.required_types), self.port.baud,
                                      self.output_period_s, self._last_stamp_ns)
            self._last_stamp_ns = stamps[-1]
            for sample, stamp_ns in zip(samples, stamps):
                if sample.orientation_xyzw is not None:
                    self._orientation_xyzw = sample.orientation_xyzw
                self.imu_pub.publish(self.imu_encoder.encode(stamp_ns, *self._orientation_xyzw,
                                                             *sample.angular_velocity_rad_s,
                                                             *sample.linear_acceleration_m_s2))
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
