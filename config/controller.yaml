# controller defaults (docs/controller.md); robot constants come from robot.yaml, not from here.
/**:
  ros__parameters:
    algorithm: afnndsc          # dsc | afdsc | afnndsc
    gain_set: robust            # paper | robust (docs/controllers.md §9)
    rate_hz: 200.0              # timer rate / expected odometry rate [Hz]; also the loop-gain guard's period
    slip_source: odom           # odom | imu | none
    slip_compensation: true
    odom_timeout_s: 0.1
    imu_timeout_s: 0.1
    on_trajectory_end: stop     # stop | hold
    rbf:
      kernel_count: 25
      centres: halton           # halton | grid
      mode: residual            # residual | full
