"""Run a launch file through the stand-in: what `ros2 launch <file> name:=value ...` would start."""
from __future__ import annotations

from launch import LaunchContext, visit
from launch.launch_description_sources import PythonLaunchDescriptionSource


def evaluate(launch_file, arguments: dict[str, str] | None = None) -> LaunchContext:
    """Load the file, call generate_launch_description() and execute it with these launch arguments.

    Unlike `ros2 launch`, an argument that no DeclareLaunchArgument declares is an error (a typo in a
    test would otherwise go unseen).
    """
    context = LaunchContext(arguments)
    visit(PythonLaunchDescriptionSource(launch_file).get_launch_description(), context)
    unknown = sorted(set(arguments or {}) - set(context.declared_arguments))
    if unknown:
        raise ValueError(f'{launch_file} declares no argument {", ".join(unknown)}')
    return context
