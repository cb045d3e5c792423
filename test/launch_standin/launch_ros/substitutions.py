"""Stand-in of launch_ros.substitutions: ExecutableInPackage."""
from __future__ import annotations

import os

from ament_index_python.packages import get_package_prefix
from launch import LaunchContext, Substitution, perform_substitutions


class ExecutableInPackage(Substitution):
    """<package prefix>/lib/<package>/<executable>, the file `ros2 run` starts; fails when it is missing."""

    def __init__(self, executable, package) -> None:
        self.executable, self.package = executable, package

    def perform(self, context: LaunchContext) -> str:
        package = perform_substitutions(context, self.package)
        executable = perform_substitutions(context, self.executable)
        path = os.path.join(get_package_prefix(package), 'lib', package, executable)
        if not os.path.isfile(path):
            raise RuntimeError(f"executable '{executable}' not found on the libexec directory of package '{package}'")
        return path
