# Physical constants of the robot (docs/model.md §2): the values of the `robot.*` table in
# wmr_control/model.py (docs/parameters.md); test/unit/test_parameter_tables.py checks they agree.
# Every node that needs them reads this file (ROS parameters `robot.*`); the pure modules load it
# with wmr_control.model.load_robot_params(). SI units throughout.
/**:
  ros__parameters:
    robot:
      mass_kg: 13.0                      # m, total mass including the wheels
      yaw_inertia_kgm2: 0.56             # J, yaw inertia about the CG, without wheel spin
      wheel_radius_m: 0.08               # r
      track_width_m: 0.6                 # 2L, distance between the driven wheels
      cg_offset_m: 0.05                  # a, CG ahead of the axle midpoint
      wheel_mass_kg: 0.8                 # m_w (part of mass_kg); wheel spin inertia = m_w r^2 / 2
      castor_offset_m: 0.35              # d_c, castor ahead of the axle midpoint
      viscous_friction: [2.0, 0.3, 1.0]  # B_x [N s/m], B_theta [N m s], B_y [N s/m] on (v, omega, lateral)
      coulomb_friction: [3.0, 0.5, 0.5]  # C_x [N], C_theta [N m], C_y [N]
      friction_smoothing: 0.01           # v_s: sgn(u) is smoothed as tanh(u / v_s)
      tyre_friction_coefficient: 0.6     # mu, tyre/floor
      cornering_stiffness_n_per_rad: 200.0  # C_alpha, per driven wheel
      slip_regularisation_speed_m_s: 0.05   # v_0 in the tyre slip angle
      torque_limit_nm: 2.5               # tau_max per wheel (about the traction limit)
      gravity_m_s2: 9.81
      encoder_ticks_per_rev: 1200
      imu_offset_m: [0.0, 0.0, 0.1]      # IMU (imu_link) position in base_link [x, y, z]
