# "Room" run: a closed 4 m x 2 m loop, 1 m clear of the walls of a 6 m x 4 m room, driven
# counter-clockwise. The robot starts at the odom origin facing +x (middle of the loop's bottom edge)
# and ends there at rest. The corners are rounded with the trajectory's corner_radius_m.
# Use with `trajectory: room` (make_trajectory('room')); the file is also a valid --params-file that
# sets the `waypoints` parameter. Layout: flat [x0, y0, x1, y1, ...] in metres, frame odom.
/**:
  ros__parameters:
    waypoints: [0.0, 0.0,
                2.0, 0.0,
                2.0, 2.0,
                -2.0, 2.0,
                -2.0, 0.0,
                0.0, 0.0]
