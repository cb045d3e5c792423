"""Declaring and validating ROS parameters the same way in every node."""
from __future__ import annotations

from typing import Any, Callable

from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.node import Node

from wmr_common.config import config_file, ros_parameters


def declare_config_group(node: Node, group: str, file_name: str) -> dict[str, Any]:
    """Declare the read-only `<group>.*` parameters with the defaults of config/<file_name>; return them.

    A parameter file (`--params-file config/robot.yaml`) or `-p robot.x:=...` overrides them; the
    caller builds and validates its record from the mapping (e.g. robot_params_from_mapping).
    """
    defaults = ros_parameters(config_file(file_name))[group]
    values = {}
    for name, default in defaults.items():
        descriptor = ParameterDescriptor(description=f'{group} constant {name} (config/{file_name})',
                                         read_only=True, dynamic_typing=True)
        values[name] = node.declare_parameter(f'{group}.{name}', default, descriptor).value
    return values


def declare(node: Node, name: str, default: Any, description: str, read_only: bool = False,
            dynamic_typing: bool = False) -> Any:
    """Declare one parameter with a description and return its value.

    `dynamic_typing` lets a number parameter take 5 as well as 5.0 (the caller validates the value).
    """
    descriptor = ParameterDescriptor(description=description, read_only=read_only, dynamic_typing=dynamic_typing)
    return node.declare_parameter(name, default, descriptor).value


def on_parameter_change(node: Node, validate: Callable[[dict[str, Any]], None]) -> None:
    """Validate every runtime change: `validate({name: value})` raises ValueError to refuse it.

    A refused change keeps the old values, and the reason goes back to the caller.
    """
    def callback(parameters) -> SetParametersResult:
        try:
            validate({p.name: p.value for p in parameters})
        except ValueError as error:
            return SetParametersResult(successful=False, reason=str(error))
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(callback)


def declare_number(node: Node, name: str, default: Any, description: str) -> Any:
    """Declare a number (or list of numbers) that takes 5 as well as 5.0; the caller validates it."""
    return declare(node, name, default, description, dynamic_typing=True)
