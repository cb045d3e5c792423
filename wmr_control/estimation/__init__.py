"""State estimation from the robot's own sensors: an EKF relative to wheel odometry (docs/estimation.md).

Pure (no rclpy). The filter estimates what the controllers need (x, y, θ, v, ω, η̇) from encoder
odometry that cannot see slip, a biased and tilted IMU and optional late pose fixes.

State (docs/estimation.md §2), n = 12:

    s = [D_x, D_y, δθ, v, ω, ξ, b_g, b_ax, b_ay, k, ρ, λ]

* D = p − p_o, δθ = θ − θ_o: the true pose minus the encoder pose (x_o, y_o, θ_o) of `odom`. The
  encoder pose is exact but for lateral slip (model.md §3.1: no longitudinal slip, θ = r(φ_r − φ_l)/2L),
  so the odometry increments drive the prediction and the filter only has to estimate the drift
  the slip adds. Its quantisation never accumulates (the counts are absolute).
* v, ω: forward speed and yaw rate; ξ = η̇ + a ω: the lateral speed of the centre of gravity, whose
  dynamics (model.md §3.5) need no ω̇: ξ̇ = k Q_η(v, ω, η̇)/m − ω v, with the nominal lateral tyre and
  friction force Q_η of §3.4 scaled by k (cornering stiffness over mass, unknown: a random walk).
* b_g: gyro z bias; b_ax, b_ay: accelerometer bias after gravity removal, in base_link axes.
* ρ, λ: the odometry's distance and turn scales (robot.yaml's wheel radius and track against the
  real ones, §8): the true travel is ρ times the encoder's, the true turn λ times the encoder's.

Measurements: wheel v and ω (odometry twist), gyro z, the accelerometer (x drives v's prediction,
y measures k Q_η/m + (d_x − a) ω̇ − d_y ω² + b_ay), zero-velocity at rest (standstill calibration) and
pose fixes, applied at their stamps by replaying a short history (exact), Mahalanobis-gated.

Modules: state (the state vector), config (parameters), inputs (what it takes and gives), gravity
(levelling), lateral_model (the tyre force), imu_check (IMU against wheels), filter (StateEstimator).
"""

