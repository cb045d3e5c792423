"""Stand-in of launch.substitutions: LaunchConfiguration."""
from __future__ import annotations

from launch import LaunchContext, Substitution


class LaunchConfiguration(Substitution):
    """The value of a launch configuration (a launch argument); fails when it is not set."""

    def __init__(self, variable_name: str, default: str | None = None) -> None:
        self.variable_name, self.default = variable_name, default

    def perform(self, context: LaunchContext) -> str:
        if self.variable_name in context.launch_configurations:
            return context.launch_configurations[self.variable_name]
        if self.default is None:
            raise RuntimeError(f"launch configuration '{self.variable_name}' does not exist")
        return self.default
