# imu_driver: WitMotion HWT901B over the WIT standard protocol (docs/imu.md).
# SI units; variances in the axis order of imu_link (x, y, z) or roll, pitch, yaw.
/**:
  ros__parameters:
    device: /dev/serial/by-id/usb-1a86_USB_Serial-if00-port0   # stable path (by-id / by-path / udev SYMLINK)
    baud: 115200                  # tried first; with configure_on_start also written to the device
    scan_bauds: [9600, 115200, 230400, 460800, 921600, 57600, 38400, 19200, 4800]   # [115200] = no scan
    scan_timeout_s: 1.0           # per baud tried; a silence this long drops the lock (>= 2 output periods)
    frame_id: imu_link
    mounting_axes: ['+x', '+y', '+z']   # sensor axis along imu_link x, y, z: flat, X arrow forward
    publish_orientation: false    # the 9-axis yaw is spoilt by motors and steel: off by default
    orientation_source: angle     # angle (0x53) | quaternion (0x59), when publish_orientation
    quaternion_order: wxyz        # meaning of the words Q0..Q3 (verify: diagnostics angle_vs_quaternion_rad)
    yaw_offset_rad: 0.0           # ENU heading (CCW from east) of the device's yaw zero
    configure_on_start: false     # true once: writes content, rate and baud with unlock ... save
    output_rate_hz: 100.0         # the device's rate: 0.2 0.5 1 2 5 10 20 50 100 125 200
    output_content: [acceleration, angular_velocity, angle]
    orientation_covariance_diagonal: [7.6e-7, 7.6e-7, 3.0e-4]        # rad²: 0.05° roll/pitch, 1° yaw
    angular_velocity_covariance_diagonal: [7.6e-7, 7.6e-7, 7.6e-7]   # (rad/s)²: 0.05 °/s
    linear_acceleration_covariance_diagonal: [9.6e-3, 9.6e-3, 9.6e-3]  # (m/s²)²: 0.01 g
    # plausibility: a sample beyond these is dropped and counted (rejected_samples); one SUM byte lets
    # about 1 in 256 damaged frames through (docs/imu.md, Plausibility)
    max_angular_rate_rad_s: 10.0              # the robot spins at 6 rad/s at most; gyro full scale is 34.9
    max_acceleration_m_s2: 39.2               # 4 g; full scale is 16 g
    max_angular_acceleration_rad_s2: 300.0    # plus 0.5 rad/s of noise between two samples
    max_acceleration_step_m_s2: 20.0          # between two samples (bumps included)
