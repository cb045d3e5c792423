"""Stand-in of launch.launch_description_sources: PythonLaunchDescriptionSource."""
from __future__ import annotations

import importlib.util
import os

from launch import LaunchDescription


class PythonLaunchDescriptionSource:
    """A .launch.py file: loaded as a module, its generate_launch_description() called."""

    def __init__(self, launch_file_path: str) -> None:
        self.location = str(launch_file_path)

    def get_launch_description(self) -> LaunchDescription:
        if not os.path.isfile(self.location):
            raise FileNotFoundError(f'launch file {self.location} does not exist')
        module_name = 'launch_file_' + os.path.basename(self.location).replace('.', '_')
        spec = importlib.util.spec_from_file_location(module_name, self.location)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        description = module.generate_launch_description()
        if not isinstance(description, LaunchDescription):
            raise TypeError(f'{self.location}: generate_launch_description() returned {description!r}')
        return description
