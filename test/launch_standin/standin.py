"""Run a launch file through the stand-in as `ros2 launch <file> name:=value ...` would, or list its
arguments as `ros2 launch <file> --show-args` does."""
from __future__ import annotations

from launch import LaunchContext, LaunchDescription, perform_substitutions, visit
from launch.actions import IncludeLaunchDescription
from launch.launch_description_sources import PythonLaunchDescriptionSource


def evaluate(launch_file, arguments: dict[str, str] | None = None) -> LaunchContext:
    """Execute the file with these launch arguments: like ros2launch, the command line becomes the
    context's argv and the file is included with every name:=value as a launch argument. As in real
    launch, nothing here refuses a name that no file declares: the launch files must do that."""
    arguments = dict(arguments or {})
    context = LaunchContext(argv=[f'{name}:={value}' for name, value in arguments.items()])
    outer = IncludeLaunchDescription(PythonLaunchDescriptionSource(launch_file), launch_arguments=arguments.items())
    visit(LaunchDescription([outer]), context)
    return context


def show_args(launch_file) -> dict[str, tuple[str | None, bool]]:
    """What --show-args lists: name -> (default text or None, conditionally included), in order."""
    description = PythonLaunchDescriptionSource(launch_file).get_launch_description()
    context = LaunchContext()
    return {a.name: (None if a.default_value is None else perform_substitutions(context, a.default_value),
                     a._conditionally_included)
            for a in description.get_launch_arguments()}
