"""Stand-in of launch.actions: DeclareLaunchArgument, IncludeLaunchDescription, ExecuteProcess, OpaqueFunction, Shutdown."""
from __future__ import annotations

from dataclasses import dataclass

from launch import Action, LaunchContext, perform_substitutions


class DeclareLaunchArgument(Action):
    """Sets the configuration to its default when it was not given; checks `choices`."""

    def __init__(self, name: str, *, default_value=None, description: str = '', choices=None, **kwargs) -> None:
        super().__init__(**kwargs)
        self.name, self.default_value, self.description = name, default_value, description
        self.choices = list(choices) if choices is not None else None

    def execute(self, context: LaunchContext):
        context.declared_arguments[self.name] = self
        if self.name not in context.launch_configurations:
            if self.default_value is None:
                raise RuntimeError(f'Required launch argument "{self.name}" was not provided.')
            context.launch_configurations[self.name] = perform_substitutions(context, self.default_value)
        value = context.launch_configurations[self.name]
        if self.choices is not None and value not in self.choices:
            raise RuntimeError(f'Argument "{self.name}" provided value "{value}" is not valid. '
                               f'Valid options are: {self.choices}')
        return None


class IncludeLaunchDescription(Action):
    """Sets its launch arguments as launch configurations of the same (unscoped) context, then
    includes the source's description, as the real action does."""

    def __init__(self, launch_description_source, *, launch_arguments=None, **kwargs) -> None:
        super().__init__(**kwargs)
        self.launch_description_source = launch_description_source
        self.launch_arguments = list(launch_arguments or [])

    def execute(self, context: LaunchContext):
        values = [(name, perform_substitutions(context, value)) for name, value in self.launch_arguments]
        context.launch_configurations.update(values)
        return [self.launch_description_source.get_launch_description()]

    def describe_sub_entities(self) -> list:
        return [self.launch_description_source.get_launch_description()]


class Shutdown(Action):
    """Ends the launched system (every process gets SIGINT, then SIGTERM and SIGKILL on time-outs)."""

    def __init__(self, *, reason: str = 'reason not given', **kwargs) -> None:
        super().__init__(**kwargs)
        self.reason = reason

    def execute(self, context: LaunchContext):
        context.shutdown_reason = self.reason
        return None


def on_exit_actions(on_exit) -> list:
    """ExecuteLocal's on_exit: an action, a list of actions, or a callable (event, context) -> actions."""
    if on_exit is None:
        return []
    if callable(on_exit) and not isinstance(on_exit, Action):
        return [on_exit]
    actions = list(on_exit) if isinstance(on_exit, (list, tuple)) else [on_exit]
    if not all(isinstance(action, Action) for action in actions):
        raise TypeError(f'on_exit must be actions or a callable, got {on_exit!r}')
    return actions


@dataclass(frozen=True)
class StartedProcess:
    """What ExecuteProcess would run, and what it would do when the process exits."""

    name: str
    cmd: list[str]
    on_exit: list


class ExecuteProcess(Action):
    """Records the command (each element one argument: text, a substitution or a list of both)."""

    def __init__(self, *, cmd, name: str | None = None, output: str = 'log', on_exit=None, **kwargs) -> None:
        super().__init__(**kwargs)
        if output not in ('log', 'screen', 'both'):
            raise ValueError(f'output must be log, screen or both, got {output!r}')
        self.cmd, self.name, self.output, self.on_exit = list(cmd), name, output, on_exit_actions(on_exit)

    def execute(self, context: LaunchContext):
        cmd = [perform_substitutions(context, part) for part in self.cmd]
        context.started.append(StartedProcess(self.name or cmd[0].rpartition('/')[2], cmd, self.on_exit))
        return None


class OpaqueFunction(Action):
    """Calls function(context, *args, **kwargs) at execution; what it returns is executed next."""

    def __init__(self, *, function, args=None, kwargs=None, **action_kwargs) -> None:
        super().__init__(**action_kwargs)
        if not callable(function):
            raise TypeError(f'OpaqueFunction expected a callable, got {function!r}')
        self.function, self.args, self.kwargs = function, list(args or []), dict(kwargs or {})

    def execute(self, context: LaunchContext):
        return self.function(context, *self.args, **self.kwargs)
