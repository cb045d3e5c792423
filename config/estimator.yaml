# state_estimator's settings for this robot: only what an operator is expected to change; every other
# estimator.* parameter keeps its default (docs/estimation.md §4 lists them all, with why).
/**:
  ros__parameters:
    estimator:
      # robot.yaml's wheel radius and track against the real ones (docs/estimation.md §3.15). auto: the
      # distance and turn scales stay 1 until a score test on the localiser's fixes finds a scale error,
      # then they are learnt for the run (a 1-2 % error otherwise costs 4-12 cm with fixes; a calibrated
      # robot's estimate is untouched). on: learnt from the start (costs a calibrated robot 0.6-0.7 mm of
      # estimator RMS). off: robot.yaml is trusted. Without fixes they stay 1 in every mode.
      odometry_scales: auto
      # how far off robot.yaml may be (1σ) once the scales are learnt; 0 keeps that scale at 1
      distance_scale_std: 0.03
      turn_scale_std: 0.03
