"""Stand-in of launch_ros.actions: Node.

Evaluates parameters as launch_ros does: files stay paths; in a dictionary a plain value keeps its
type, a substitution (or a list of text and substitutions) becomes one string read as YAML (so
'true' is a bool and '11' an int), a list of such lists a list of strings, and ParameterValue with
value_type=str the bare text. `StartedNode.command()` is the command line `ros2 launch` would run:
the dictionaries written to files under `/**`, passed as --params-file in order after the files.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml
from launch import Action, LaunchContext, Substitution, perform_substitutions
from launch.actions import on_exit_actions
from launch_ros.parameter_descriptions import ParameterValue
from launch_ros.substitutions import ExecutableInPackage
from rclpy.validate_namespace import validate_namespace

SCALARS = (bool, int, float, str)


def value_from_yaml(name: str, text: str) -> Any:
    """A substitution's text as a parameter value: YAML scalar (bool, int, float, str)."""
    value = yaml.safe_load(text) if text else ''
    if type(value) not in SCALARS:
        raise TypeError(f'parameter {name}: {text!r} reads as {type(value).__name__}, not a scalar; '
                        f'wrap it in ParameterValue(..., value_type=str)')
    return value


def _is_substitution_text(value) -> bool:
    return isinstance(value, (list, tuple)) and any(isinstance(v, Substitution) for v in value) \
        and all(isinstance(v, (str, Substitution)) for v in value)


def evaluate_value(context: LaunchContext, name: str, value) -> Any:
    if isinstance(value, ParameterValue):
        return value.evaluate(context)
    if isinstance(value, SCALARS):
        return value
    if isinstance(value, Substitution) or _is_substitution_text(value):
        return value_from_yaml(name, perform_substitutions(context, value))
    if isinstance(value, (list, tuple)) and value:
        items = [value_from_yaml(name, perform_substitutions(context, v)) if isinstance(v, (list, tuple)) else v
                 for v in value]
        types = {type(v) for v in items}
        if types == {int, float}:
            return [float(v) for v in items]
        if len(types) == 1 and types <= set(SCALARS):
            return items
    raise TypeError(f'parameter {name}: {value!r} is not a value launch_ros accepts '
                    f'(a scalar, a substitution, or a non-empty list of one type)')


@dataclass(frozen=True)
class StartedNode:
    """What a Node action would run."""

    package: str
    executable: str
    executable_path: str
    namespace: str                      # absolute
    parameters: list[Path | dict]       # files and evaluated dictionaries, in order
    output: str
    on_exit: list                       # actions run when the process exits
    remappings: tuple = ()              # (from, to) topic names

    @property
    def parameter_files(self) -> list[Path]:
        return [p for p in self.parameters if isinstance(p, Path)]

    def command(self, directory: Path) -> list[str]:
        """The executable and its --ros-args; dictionaries become files in `directory`."""
        args = ['--ros-args', '-r', f'__ns:={self.namespace}']
        for old, new in self.remappings:
            args += ['-r', f'{old}:={new}']
        for index, params in enumerate(self.parameters):
            if isinstance(params, dict):
                path = Path(directory) / f'launch_params_{self.executable}_{index}.yaml'
                path.write_text(yaml.dump({'/**': {'ros__parameters': params}}, default_flow_style=False))
                params = path
            args += ['--params-file', str(params)]
        return [self.executable_path] + args


class Node(Action):
    """A ROS node of a package: its executable with namespace, parameters and topic remappings."""

    def __init__(self, *, executable, package, namespace=None, parameters=None, output: str = 'log', on_exit=None,
                 remappings=None, **kwargs) -> None:
        super().__init__(**kwargs)
        if output not in ('log', 'screen', 'both'):
            raise ValueError(f'output must be log, screen or both, got {output!r}')
        self.executable, self.package, self.namespace = executable, package, namespace
        self.parameters, self.output, self.on_exit = list(parameters or []), output, on_exit_actions(on_exit)
        self.remappings = list(remappings or [])

    def execute(self, context: LaunchContext):
        namespace = perform_substitutions(context, self.namespace) if self.namespace is not None else ''
        namespace = namespace.rstrip('/') or '/'
        namespace = namespace if namespace.startswith('/') else '/' + namespace
        validate_namespace(namespace)
        parameters = []
        for params in self.parameters:
            if isinstance(params, dict):
                parameters.append({name: evaluate_value(context, name, value) for name, value in params.items()})
            else:
                parameters.append(Path(perform_substitutions(context, params)))
        context.started.append(StartedNode(
            package=perform_substitutions(context, self.package),
            executable=perform_substitutions(context, self.executable),
            executable_path=ExecutableInPackage(self.executable, self.package).perform(context),
            namespace=namespace, parameters=parameters, output=self.output, on_exit=self.on_exit,
            remappings=tuple((perform_substitutions(context, a), perform_substitutions(context, b))
                             for a, b in self.remappings)))
        return None
