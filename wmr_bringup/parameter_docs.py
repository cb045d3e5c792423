"""Every node's parameter table, where the docs show it and which config file sets it.

`python -m wmr_bringup.parameter_docs` rewrites the tables in docs/*.md (between
`<!-- parameters: NAME -->` and `<!-- end parameters -->`) from the tables in the code;
test/unit/test_parameter_tables.py fails when they differ, and checks config/*.yaml against them.
"""
from __future__ import annotations

import importlib
import re
import sys
from pathlib import Path

from wmr_common.parameters import Schema, render_markdown

REPO = Path(__file__).resolve().parent.parent
GROUP_LINKS = {'robot.': "the robot's constants, fixed: [parameters.md](parameters.md#robot), config/robot.yaml",
               'motor.': "the drive's constants, fixed: [parameters.md](parameters.md#motor), config/motor.yaml",
               'drive_limits.': 'plausible TELEMETRY, fixed: [parameters.md](parameters.md#motor), config/motor.yaml'}


def schemas() -> dict[str, Schema]:
    """{table name: Schema}: the seven nodes and the robot / motor groups they share."""
    tables = {name: importlib.import_module(module).PARAMETERS for name, module in (
        ('controller', 'wmr_control.controller_node'), ('trajectory_publisher', 'wmr_control.trajectory_node'),
        ('sim_stub', 'wmr_sim_stub.sim_node'), ('hw_bridge', 'wmr_hw_bridge.bridge_node'),
        ('imu_driver', 'wmr_hw_bridge.imu_node'), ('recorder', 'wmr_bringup.recorder_node'),
        ('state_estimator', 'wmr_control.estimator_node'))}
    tables['robot'] = Schema('robot', importlib.import_module('wmr_control.model').ROBOT_PARAMETERS)
    motor = importlib.import_module('wmr_hw_bridge.motor_model')
    tables['motor'] = Schema('motor', motor.MOTOR_PARAMETERS + motor.DRIVE_LIMIT_PARAMETERS)
    return tables


CONFIG_FILES = {'controller.yaml': 'controller', 'trajectory.yaml': 'trajectory_publisher',
                'hw_bridge.yaml': 'hw_bridge', 'imu.yaml': 'imu_driver', 'robot.yaml': 'robot', 'motor.yaml': 'motor',
                'estimator.yaml': 'state_estimator'}
"""config/<file>: the table its keys belong to."""
FOREIGN_CONFIG_FILES = {'nav2_planner.yaml': "Nav2's map_server and planner_server (docs/trajectories.md)"}
"""config/<file> of nodes that are not the package's: checked only for PyYAML and rcl reading alike."""

_BLOCK = re.compile(r'(<!-- parameters: (\w+) -->\n)(.*?)(<!-- end parameters -->)', re.S)


def render(name: str, tables: dict[str, Schema]) -> str:
    """The table `name` as the docs show it (the robot and motor groups by a link, except in their own)."""
    own = {'robot': ('robot.',), 'motor': ('motor.', 'drive_limits.')}.get(name, ())
    links = {prefix: link for prefix, link in GROUP_LINKS.items() if prefix not in own}
    return render_markdown(tables[name], links)


def rendered_docs(path: Path, tables: dict[str, Schema]) -> str:
    """The text of a docs file with each of its parameter blocks rendered afresh."""
    return _BLOCK.sub(lambda m: m.group(1) + render(m.group(2), tables) + m.group(4), path.read_text(encoding='utf-8'))


def docs_blocks(path: Path) -> list[str]:
    """The table names of the parameter blocks of a docs file."""
    return [m.group(2) for m in _BLOCK.finditer(path.read_text(encoding='utf-8'))]


def main() -> int:
    tables = schemas()
    for path in sorted((REPO / 'docs').glob('*.md')):
        text = rendered_docs(path, tables)
        if text != path.read_text(encoding='utf-8'):
            path.write_text(text, encoding='utf-8')
            print(f'updated {path.relative_to(REPO)}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
