# state_estimator's settings for this robot: only what an operator is expected to change; every other
# estimator.* parameter keeps its default (docs/estimation.md §4 lists them all, with why).
/**:
  ros__parameters:
    estimator:
      # How far robot.yaml's wheel radius and track may be from the real ones (docs/estimation.md §3.15).
      # 0: robot.yaml is calibrated (e.g. UMBmark) and trusted. 0.03: not calibrated; the distance and
      # turn scales are then learnt from the localiser's fixes (a 1-2 % error otherwise costs 4-12 cm with
      # fixes), at 0.6-0.7 mm more estimator RMS on a calibrated robot. Without fixes they stay 1.
      distance_scale_std: 0.0
      turn_scale_std: 0.0
