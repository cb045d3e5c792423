"""The filter's state vector: its layout and the bands its scales are clamped to (docs/estimation.md §2)."""
from __future__ import annotations


N_STATES = 12
DX, DY, DTH, V, W, XI, BG, BAX, BAY, K, RHO, LAM = range(N_STATES)
STATE_NAMES = ('drift_x_m', 'drift_y_m', 'drift_yaw_rad', 'v_m_s', 'omega_rad_s', 'cg_lateral_speed_m_s',
               'gyro_bias_rad_s', 'accel_bias_x_m_s2', 'accel_bias_y_m_s2', 'lateral_force_scale',
               'distance_scale', 'turn_scale')

K_RANGE = (0.2, 5.0)  # physically sensible band of the lateral-force scale
SCALE_RANGE = (0.8, 1.25)   # the odometry scales ρ, λ: a wheel radius or track 20-25 % off is not a calibration error
