# trajectory_publisher defaults: the paper's circle (docs/controllers.md §10), 100 points per second.
# Parameters and message layout: docs/trajectories.md. SI units; angles in rad.
/**:
  ros__parameters:
    trajectory: circle          # circle | line | lemniscate | room | corridor | path/to/waypoints.yaml | none (plans only)
    duration_s: 0.0             # 0: the trajectory's own (circle 60, line 30, lemniscate 40); 0 for waypoint paths
    start_time_s: 0.0           # header.stamp of the reference; 0: start when received
    rate_hz: 100.0              # points per second (>= 50)
    frame_id: odom
    circle:                     # x = cx + R cos(2πt/T), y = cy + R sin(2πt/T)
      radius_m: 5.0
      period_s: 30.0
      centre_x_m: 0.0
      centre_y_m: 0.0
    line:                       # p = p0 + v t (cos φ, sin φ)
      start_x_m: 0.0
      start_y_m: 1.0
      heading_rad: 1.0303768265243125   # atan2(5, 3)
      speed_m_s: 1.0
    lemniscate:                 # x = cx + A sin(2πt/T), y = cy + B sin(4πt/T)
      amplitude_x_m: 4.0
      amplitude_y_m: 2.0
      period_s: 20.0
      centre_x_m: 0.0
      centre_y_m: 0.0
    waypoints: []               # [x0, y0, x1, y1, ...] replacing the waypoint file; empty: the file's
    path:                       # waypoint paths (room, corridor, a file)
      corner_radius_m: 0.5
      max_speed_m_s: 1.0
      max_accel_m_s2: 0.5
      max_lateral_accel_m_s2: 0.8
      start_speed_m_s: 0.0
      end_speed_m_s: 0.0
    plan:                       # planned paths on `plan` (nav_msgs/Path); limits from path.* above
      lead_time_s: 0.5          # a replan is spliced in at its stamp + this
      simplify_tolerance_m: 0.05
      corner_deviation_m: 0.2   # a fillet passes at most this far from its corner
      min_corner_radius_m: 0.1  # the curvature bound
      turn_rate_rad_s: 1.0      # peak rate of the turn on the spot that starts a plan from rest
      max_yaw_rate_step_rad_s: 0.6   # largest step of the yaw rate where the curvature steps
