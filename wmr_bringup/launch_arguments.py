"""Refusing launch arguments nobody declared (docs/robot.md, "Launch arguments").

`ros2 launch` turns every `name:=value` of its command line into a launch configuration and never
checks the name, so a misspelt argument (`algoritm:=dsc`) would be silently ignored. The package's
launch files call `reject_unknown_arguments` first (an OpaqueFunction): it compares the command
line's names with the arguments the launch description declares, its included files' too (what
`--show-args` lists), and raises with the unknown names and the closest declared ones; launch then
stops before anything starts, with exit code 1. Only the outermost of the package's files checks
(the included ones see the command line of the file that includes them). Pure: duck-typed over the
launch API, no import of it.
"""
from __future__ import annotations

import difflib
from typing import Iterable, Sequence

# launch configurations that launch itself reads (launch.descriptions.Executable, ExecuteLocal)
LAUNCH_OWN_ARGUMENTS = ('launch-prefix', 'launch-prefix-filter', 'sigterm_timeout', 'sigkill_timeout')
CHECKED = 'wmr_launch_arguments_checked'     # launch-context global: the outermost file has checked
COMMAND_LATENCY_S = '0.002'
"""The wall-clock graphs' `command_latency_s` (mock_hardware.launch.py, robot.launch.py): measured on the
mock-hardware graph (bench/bench_command_latency.py, docs/controllers.md §16)."""


WHEEL_ODOMETRY_FRAME = 'odom'
"""The frame of the wheel odometry every graph's source publishes (sim_stub; hw_bridge's odom_frame_id,
config/hw_bridge.yaml; REP-105)."""


def world_frame_problem(estimator: bool, world_frame: str) -> str:
    """'' if the controller's odometry can be in world_frame, else the reason: without state_estimator the
    controller takes the wheel odometry, in WHEEL_ODOMETRY_FRAME, and refuses odometry in another frame
    than the reference's (docs/interfaces.md "Controller inputs"), so it would never move."""
    if estimator or world_frame == WHEEL_ODOMETRY_FRAME:
        return ''
    return (f"world_frame:={world_frame} needs estimator:=true: without state_estimator the controller's odometry is "
            f"the wheel odometry, in '{WHEEL_ODOMETRY_FRAME}', and it refuses odometry in another frame than the reference's")


def command_line_names(argv: Sequence[str]) -> list[str]:
    """The names of the `name:=value` items of a launch command line, in order, once each."""
    names: list[str] = []
    for item in argv:
        name, separator, _ = item.partition(':=')
        if separator and name and name not in names:
            names.append(name)
    return names


def unknown_arguments_message(given: Iterable[str], declared: Iterable[str]) -> str:
    """'' when every given name is declared (or launch's own), else the reason, with suggestions."""
    declared = list(declared)
    known = set(declared) | set(LAUNCH_OWN_ARGUMENTS)
    unknown = [name for name in given if name not in known]
    if not unknown:
        return ''
    parts = []
    for name in unknown:
        close = difflib.get_close_matches(name, declared, n=1)
        parts.append(f"'{name}'" + (f" (did you mean '{close[0]}'?)" if close else ''))
    return (f'unknown launch argument{"s" if len(unknown) > 1 else ""} {", ".join(parts)}; '
            f'this launch file takes: {", ".join(sorted(declared))} (see --show-args)')


def reject_unknown_arguments(context, description) -> list:
    """OpaqueFunction body: raise RuntimeError if the command line names an undeclared argument."""
    if context.get_locals_as_dict().get(CHECKED):
        return []
    context.extend_globals({CHECKED: True})
    declared = [argument.name for argument in description.get_launch_arguments()]
    message = unknown_arguments_message(command_line_names(context.argv), declared)
    if message:
        raise RuntimeError(message)
    return []
