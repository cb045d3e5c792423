# Nav2's planner_server (NavFn) as the path planner of wmr, without Nav2's controller_server:
# map_server + planner_server + lifecycle_manager; wmr's trajectory_publisher (trajectory: none)
# takes every computed path from `plan` and the controller tracks it. docs/trajectories.md
# "Wiring Nav2's planner_server". Every frame is wmr's world frame `odom`: a plan in another frame is
# refused. The costmap also needs the odom -> base_link transform (e.g. robot_localization's ekf_node
# with publish_tf: true). Give the map with `-p yaml_filename:=...` on map_server.
map_server:
  ros__parameters:
    yaml_filename: ""
    frame_id: odom                 # the map is drawn in odom: the run starts at its origin
    topic_name: map

planner_server:
  ros__parameters:
    expected_planner_frequency: 1.0
    planner_plugins: ["GridBased"]
    GridBased:
      plugin: "nav2_navfn_planner::NavfnPlanner"
      tolerance: 0.2               # m, a goal this close to an obstacle is still planned to
      use_astar: false             # Dijkstra on the inflated costs keeps the path off the walls
      allow_unknown: false

global_costmap:
  global_costmap:
    ros__parameters:
      global_frame: odom           # = trajectory_publisher's frame_id
      robot_base_frame: base_link
      update_frequency: 1.0
      publish_frequency: 1.0
      resolution: 0.05             # m; plan.simplify_tolerance_m is one cell
      robot_radius: 0.4            # m: 0.6 m track plus wheels, castor 0.35 m ahead (config/robot.yaml)
      track_unknown_space: false
      always_send_full_costmap: true
      plugins: ["static_layer", "inflation_layer"]
      static_layer:
        plugin: "nav2_costmap_2d::StaticLayer"
        map_subscribe_transient_local: true
      inflation_layer:
        plugin: "nav2_costmap_2d::InflationLayer"
        inflation_radius: 0.7      # m, costs fall off beyond the robot radius
        cost_scaling_factor: 3.0

lifecycle_manager_planning:
  ros__parameters:
    autostart: true
    node_names: ["map_server", "planner_server"]
