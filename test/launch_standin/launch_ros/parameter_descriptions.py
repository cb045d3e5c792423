"""Stand-in of launch_ros.parameter_descriptions: ParameterValue (value_type=str only)."""
from __future__ import annotations

from launch import LaunchContext, perform_substitutions


class ParameterValue:
    """A parameter value from substitutions; value_type=str keeps the text as it is (no YAML reading)."""

    def __init__(self, value, *, value_type=None) -> None:
        if value_type is not str:
            raise NotImplementedError('the stand-in knows ParameterValue(..., value_type=str) only')
        self.value, self.value_type = value, value_type

    def evaluate(self, context: LaunchContext) -> str:
        return perform_substitutions(context, self.value)
