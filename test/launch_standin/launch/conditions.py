"""Stand-in of launch.conditions: IfCondition, UnlessCondition, LaunchConfigurationEquals."""
from __future__ import annotations

from launch import Condition, LaunchContext, perform_substitutions


def evaluate_condition_expression(context: LaunchContext, expression) -> bool:
    """'true'/'1' or 'false'/'0' (stripped, any case); anything else is an error, as in launch."""
    text = perform_substitutions(context, expression).strip().lower()
    if text in ('true', '1'):
        return True
    if text in ('false', '0'):
        return False
    raise ValueError(f'condition expression {text!r} is not one of true, 1, false, 0')


class IfCondition(Condition):
    def __init__(self, predicate_expression) -> None:
        self.predicate_expression = predicate_expression

    def evaluate(self, context: LaunchContext) -> bool:
        return evaluate_condition_expression(context, self.predicate_expression)


class UnlessCondition(Condition):
    def __init__(self, predicate_expression) -> None:
        self.predicate_expression = predicate_expression

    def evaluate(self, context: LaunchContext) -> bool:
        return not evaluate_condition_expression(context, self.predicate_expression)


class LaunchConfigurationEquals(Condition):
    """True when the launch configuration's text equals the expected value."""

    def __init__(self, launch_configuration_name: str, expected_value) -> None:
        self.name, self.expected_value = launch_configuration_name, expected_value

    def evaluate(self, context: LaunchContext) -> bool:
        if self.name not in context.launch_configurations:
            raise RuntimeError(f'launch configuration {self.name!r} is not set')
        return context.launch_configurations[self.name] == perform_substitutions(context, self.expected_value)
