"""The rclpy side of the parameter tables (wmr_common.parameters, docs/parameters.md): declare a
node's Schema, keep its validated values, refuse bad changes with the reason, apply good ones.

Every parameter is declared with dynamic typing, so rcl never throws at a value of the wrong type
(`-p baud:=fast`, a scalar for a list): the table judges it and the node exits with
`error: <reason>` (node_runtime.run_nodes). At run time a change is validated with all the other
values (Schema.update); a refused change keeps every old value and returns the reason; an accepted
one reaches the node's `apply(values, changed_names)` after rclpy stored it. A request rclpy's own
parameter services cannot convert is answered with the reason (guard_parameter_services).
"""
from __future__ import annotations

from typing import Any, Callable, Mapping

from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rcl_interfaces.srv import (
    DescribeParameters,
    GetParameters,
    GetParameterTypes,
    ListParameters,
    SetParameters,
    SetParametersAtomically,
)
from rclpy.node import Node

from wmr_common.parameters import Param, ParameterError, Schema


def _descriptor(param: Param) -> ParameterDescriptor:
    unit = f' [{param.unit}]' if param.unit else ''
    when = 'changes at run time' if param.dynamic else 'fixed at start-up'
    return ParameterDescriptor(description=f'{param.description}{unit}; {param.requirement()}; {when}',
                               dynamic_typing=True)


def _ros_default(param: Param) -> Any:
    """The default as rclpy takes it: lists as lists, an empty list or None as "not set"."""
    default = param.default
    if isinstance(default, (list, tuple)):
        return list(default) or None
    return default


def refuse_sim_time(reason: str) -> Callable[[Mapping[str, Any], bool], None]:
    """An `others` check for a node that stamps with the host clock: use_sim_time must stay false."""
    def check(values: Mapping[str, Any], starting: bool) -> None:  # the same at start and on change
        if values.get('use_sim_time'):
            raise ParameterError(f'{reason}: use_sim_time must be false')
    return check


class NodeParameters:
    """A Schema declared on a node; `values` holds the validated, normalised values in use.

    `others(values, starting)` judges the node's parameters outside the table (use_sim_time), at start-up
    (starting True) and on change;
    `apply(values, changed)` is called after an accepted change with the new values.
    """

    def __init__(self, node: Node, schema: Schema, apply: Callable[[dict, set], None] | None = None,
                 others: Callable[[Mapping[str, Any], bool], None] | None = None) -> None:
        self.schema, self._apply, self._others = schema, apply, others
        raw = {}
        for param in schema.params:
            value = node.declare_parameter(param.name, _ros_default(param), _descriptor(param)).value
            if value is not None or param.optional:   # not set: the table's default
                raw[param.name] = value
        if others is not None:
            try:
                others({'use_sim_time': node.get_parameter('use_sim_time').value}, True)
            except Exception as error:   # refused with the reason, whatever it raised
                raise ParameterError(str(error)) from None
        self.values: dict[str, Any] = schema.validate(raw)
        self._pending: dict[str, Any] | None = None
        node.add_on_set_parameters_callback(self._on_set)
        node.add_post_set_parameters_callback(self._on_post_set)
        guard_parameter_services(node)

    def __getitem__(self, name: str) -> Any:
        return self.values[name]

    def _on_set(self, parameters) -> SetParametersResult:
        changes = {p.name: p.value for p in parameters}
        table = self.schema.by_name
        ours = {name: value for name, value in changes.items() if name in table}
        others = {name: value for name, value in changes.items() if name not in table}
        try:
            if others and self._others is not None:
                self._others(others, False)
            self._pending = self.schema.update(self.values, ours) if ours else None
        except Exception as error:   # no value of any type may crash the node
            self._pending = None
            return SetParametersResult(successful=False, reason=str(error) or type(error).__name__)
        return SetParametersResult(successful=True)

    def _on_post_set(self, parameters) -> None:
        pending, self._pending = self._pending, None
        if pending is None:
            return
        changed = {p.name for p in parameters if p.name in pending}
        self.values = pending
        if self._apply is not None:
            self._apply(pending, changed)


def guard_parameter_services(node: Node) -> None:
    """Answer a malformed request to the node's parameter services with the reason instead of dying.

    rclpy's services (rclpy/parameter_service.py) convert the request before any of our checks and
    let what that raises out of the executor: a SetParameters request whose ParameterValue has an
    unknown type (255) ended every node with `ValueError: 255 is not a valid Parameter.Type`. Each
    parameter of a SetParameters request is now set on its own, as rclpy does, and one that raises is
    refused with the reason; a failing atomic set is refused as a whole (nothing was set: the
    conversion comes first); a failing query gets an empty answer. The guard wraps the callbacks once.
    """
    for service in node.services:
        original = service.callback
        if getattr(original, '_wmr_guarded', False):
            continue
        if service.srv_type is SetParameters:
            service.callback = _guarded_set(original, node)
        elif service.srv_type is SetParametersAtomically:
            service.callback = _guarded(original, node, lambda response, reason: setattr(
                response, 'result', SetParametersResult(successful=False, reason=reason)))
        elif service.srv_type in (DescribeParameters, GetParameters, GetParameterTypes, ListParameters):
            service.callback = _guarded(original, node, lambda response, reason: None)


def _reason(request_name: str, error: Exception) -> str:
    return f'{request_name}: {type(error).__name__}: {error}'


def _guarded(original, node: Node, refuse):
    def callback(request, response):
        try:
            return original(request, response)
        except Exception as error:   # a malformed request: answered, the node runs on
            answer = type(response)()
            reason = _reason('malformed request', error)
            refuse(answer, reason)
            node.get_logger().warning(f'parameter service: {reason}', throttle_duration_sec=5.0)
            return answer
    callback._wmr_guarded = True
    return callback


def _guarded_set(original, node: Node):
    def callback(request, response):
        for parameter in request.parameters:
            try:
                result = original(SetParameters.Request(parameters=[parameter]), SetParameters.Response()).results[0]
            except Exception as error:   # refused with the reason; the others are set as usual
                result = SetParametersResult(successful=False, reason=_reason(parameter.name, error))
                node.get_logger().warning(f'parameter service: {result.reason}', throttle_duration_sec=5.0)
            response.results.append(result)
        return response
    callback._wmr_guarded = True
    return callback
