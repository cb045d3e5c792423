# hw_bridge: serial bridge to the STM32F407 motor board (docs/hw_bridge.md, docs/protocol.md).
# Use with config/robot.yaml and config/motor.yaml. SI units; covariances in the ROS order
# (x, y, z, roll, pitch, yaw); 1.0e+6 marks what wheel odometry cannot observe. Exponents carry a
# sign and mantissas a dot (1.0e+6, not 1.0e6): YAML 1.1 readers such as PyYAML take 1.0e6 for a string.
/**:
  ros__parameters:
    device: /dev/serial/by-id/usb-wmr_motor_board-if00   # stable path (by-id / by-path), not ttyACM0
    baud: 921600                  # ignored by USB CDC; a UART carries about baud / 10 bytes per second
    control_mode: torque          # torque (board current loop) | duty (motor model, config/motor.yaml)
    command_timeout_s: 0.1        # older cmd_wheel_effort -> zero torque, then disarm (capped by watchdog_ms)
    telemetry_timeout_s: 0.1      # no TELEMETRY this long -> zero torque, disarm until a fresh command (<= 0.5)
    duty_feedforward_full_nm: 0.05  # duty mode: back-EMF feed-forward in full from this torque up, less below, none at 0
    heartbeat_hz: 50.0            # >= 20, and at least two heartbeats per watchdog period
    watchdog_ms: 200              # board zeroes and disarms after this long without a valid command
    telemetry_hz: 500             # board -> host TELEMETRY rate (1 ... 1000)
    odom_frame_id: odom
    base_frame_id: base_link
    initial_pose: [0.0, 0.0, 0.0] # pose of base_link in odom at start-up [x m, y m, yaw rad]
    pose_covariance_diagonal: [1.0e-3, 1.0e-3, 1.0e+6, 1.0e+6, 1.0e+6, 1.0e-2]
    twist_covariance_diagonal: [1.0e-3, 1.0e+6, 1.0e+6, 1.0e+6, 1.0e+6, 1.0e-3]   # linear.y: lateral slip, unseen
