"""The package's configuration files: where they are (source tree or installed share/) and how a ROS
parameter YAML file reads. Pure: no rclpy; PyYAML only when a file is read."""
from __future__ import annotations

from pathlib import Path
from typing import Any

SOURCE_CONFIG_DIR = Path(__file__).resolve().parent.parent / 'config'


def config_file(name: str) -> Path:
    """A file of the package's config/: the source tree's, else the installed share/wmr/config/."""
    path = SOURCE_CONFIG_DIR / name
    if path.exists():
        return path
    from ament_index_python.packages import get_package_share_directory  # installed case

    return Path(get_package_share_directory('wmr')) / 'config' / name


def ros_parameters(path: Path) -> dict[str, Any]:
    """The `/**: ros__parameters:` mapping of a ROS parameter YAML file."""
    import yaml  # only needed when reading files

    try:
        with open(path, encoding='utf-8') as f:
            document = yaml.safe_load(f) or {}
    except (yaml.YAMLError, UnicodeDecodeError) as error:   # ValueError with the file named, not a traceback
        raise ValueError(f'{path}: not a YAML file: {error}') from None
    try:
        parameters = document['/**']['ros__parameters']
    except (KeyError, TypeError):
        raise ValueError(f'{path}: expected a "/**: ros__parameters:" block') from None
    if not isinstance(parameters, dict):
        raise ValueError(f'{path}: "/**: ros__parameters:" must be a mapping, got {parameters!r}')
    return parameters
