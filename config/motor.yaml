# DC gearmotor constants of the drive (docs/protocol.md §7.1): a BTS7960 driving a 24 V brushed motor
# with a 30:1 gearbox. Read by hw_bridge (duty mode: torque -> duty; both modes: measured current ->
# wheel torque) and by mock_board (current from torque, duty -> torque). SI units at the motor shaft.
# The values of the `motor.*` table in wmr_hw_bridge/motor_model.py; a test checks they agree.
/**:
  ros__parameters:
    motor:
      resistance_ohm: 0.9               # R, armature: stall current 26.7 A at 24 V
      torque_constant_nm_per_a: 0.035   # k_t: 1.05 N·m of wheel torque per A through the 30:1 gearbox
      back_emf_v_s_per_rad: 0.035       # k_e: no-load wheel rate 22.9 rad/s (1.83 m/s) at 24 V
      gear_ratio: 30.0                  # G, motor revolutions per wheel revolution
    drive_limits:                       # TELEMETRY outside these is refused: sample dropped, zero torque
      bus_voltage_min_v: 18.0           # a 24 V pack below this is empty or the reading is broken
      bus_voltage_max_v: 30.0           # above the BTS7960's 27.5 V rating plus margin: not a real reading
      max_wheel_rate_rad_s: 40.0        # no-load rate at 30 V is 28.6 rad/s (2.3 m/s); a faster reading is a glitch
