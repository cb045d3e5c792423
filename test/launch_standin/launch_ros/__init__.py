"""Test stand-in for the ROS 2 `launch_ros` package: Node, ExecutableInPackage, ParameterValue
(see test/launch_standin/launch/__init__.py)."""
