# "Corridor" run: an L-shaped corridor, 2 m wide. The robot starts at the odom origin facing +x along
# the corridor's centre line, drives 10 m, turns left round the corner and drives 6 m up the second
# leg, ending at rest. The corner is rounded with the trajectory's corner_radius_m.
# Use with `trajectory: corridor` (make_trajectory('corridor')); the file is also a valid --params-file
# that sets the `waypoints` parameter. Layout: flat [x0, y0, x1, y1, ...] in metres, frame odom.
/**:
  ros__parameters:
    waypoints: [0.0, 0.0,
                10.0, 0.0,
                10.0, 6.0]
