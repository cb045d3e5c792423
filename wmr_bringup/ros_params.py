"""Declaring and validating ROS parameters the same way in every node."""
from __future__ import annotations

from typing import Any, Callable

from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.node import Node

from wmr_control.model import ROBOT_PARAM_NAMES, RobotParams, config_file, robot_params_from_mapping, ros_parameters


def declare_robot_params(node: Node) -> RobotParams:
    """Declare the read-only `robot.*` parameters (defaults: the package's robot.yaml) and build RobotParams.

    A parameter file (`--params-file config/robot.yaml`) or `-p robot.x:=...` overrides them; an
    invalid value raises ValueError with the reason.
    """
    defaults = ros_parameters(config_file('robot.yaml'))['robot']
    values = {}
    for name in ROBOT_PARAM_NAMES:
        descriptor = ParameterDescriptor(description=f'robot constant {name} (config/robot.yaml)',
                                         read_only=True, dynamic_typing=True)
        values[name] = node.declare_parameter(f'robot.{name}', defaults[name], descriptor).value
    return robot_params_from_mapping(values)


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
