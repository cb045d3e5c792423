"""Test stand-in for the ROS 2 `launch` package (not installable from PyPI: docs/toolchain.md §6).

Only the part of the real API that the package's launch files use, with the real names, arguments
and semantics (an include shares the launch configurations; a condition is 'true'/'1'/'false'/'0';
choices are checked; a missing configuration fails; `get_launch_arguments` finds the declarations of
included files too, as `--show-args` lists them; the command line is `context.argv`, and launch
itself ignores names nobody declared). Instead of starting processes, execution records what would
be started, with its `on_exit` actions, in `LaunchContext.started`; test/launch_standin/standin.py
drives it as `ros2 launch` does. What happens to the processes themselves (signals, exits) is tested
on the real executables (test_signals.py, test_sim_run_end.py), not here.
Never installed: the tests put test/launch_standin on sys.path themselves.
"""
from __future__ import annotations

from typing import Any, Iterable


class Substitution:
    """Something that becomes text when the launch runs."""

    def perform(self, context: LaunchContext) -> str:
        raise NotImplementedError


def perform_substitutions(context: LaunchContext, value: Any) -> str:
    """Text of a string, a substitution, or a list of both (concatenated), as launch.utilities does."""
    if isinstance(value, str):
        return value
    if isinstance(value, Substitution):
        return value.perform(context)
    if isinstance(value, (list, tuple)):
        return ''.join(perform_substitutions(context, part) for part in value)
    raise TypeError(f'not a substitution: {value!r}')


class LaunchContext:
    """Launch configurations, the command line (argv), globals, the declared arguments and what the launch started."""

    def __init__(self, launch_configurations: dict[str, str] | None = None, argv: list[str] | None = None) -> None:
        self.launch_configurations: dict[str, str] = dict(launch_configurations or {})
        self.argv: list[str] = list(argv or [])
        self.declared_arguments: dict[str, Any] = {}
        self.started: list[Any] = []
        self._globals: dict[str, Any] = {}
        self.shutdown_reason: str | None = None

    def extend_globals(self, extensions: dict[str, Any]) -> None:
        self._globals.update(extensions)

    def get_locals_as_dict(self) -> dict[str, Any]:
        return dict(self._globals)


class Condition:
    """Decides at execution whether an action runs."""

    def evaluate(self, context: LaunchContext) -> bool:
        raise NotImplementedError


class Action:
    """An entity with an optional condition; `execute` may return more entities to visit."""

    def __init__(self, *, condition: Condition | None = None) -> None:
        self.condition = condition

    def execute(self, context: LaunchContext) -> Iterable | None:
        raise NotImplementedError

    def describe_sub_entities(self) -> list:
        """What the action would include, known without executing it (an included file's description)."""
        return []


class LaunchDescription:
    """An ordered list of entities, visited depth first (the real LaunchService's order)."""

    def __init__(self, initial_entities: Iterable | None = None) -> None:
        self.entities = list(initial_entities or [])

    def add_action(self, action) -> None:
        self.entities.append(action)

    def get_launch_arguments(self) -> list:
        """Every DeclareLaunchArgument here and in included descriptions, depth first, first of a name
        kept; `_conditionally_included` set as the real method sets it (what --show-args marks with *)."""
        from launch.actions import DeclareLaunchArgument  # noqa: PLC0415 (the module imports this one)
        found: list = []

        def walk(entities, conditional: bool) -> None:
            for entity in entities:
                if isinstance(entity, DeclareLaunchArgument):
                    if entity.name not in [a.name for a in found]:
                        entity._conditionally_included = conditional or entity.condition is not None
                        found.append(entity)
                elif isinstance(entity, LaunchDescription):
                    walk(entity.entities, conditional)
                elif isinstance(entity, Action):
                    walk(entity.describe_sub_entities(), conditional or entity.condition is not None)
        walk(self.entities, False)
        return found


def visit(entity, context: LaunchContext) -> None:
    """Execute `entity` and, depth first, whatever it yields."""
    if isinstance(entity, LaunchDescription):
        for child in entity.entities:
            visit(child, context)
        return
    if not isinstance(entity, Action):
        raise TypeError(f'not a launch entity: {entity!r}')
    if entity.condition is not None and not entity.condition.evaluate(context):
        return
    for child in entity.execute(context) or []:
        visit(child, context)
