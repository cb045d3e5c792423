"""Every config value reads as the same value of the same type in PyYAML and in rcl (issue 9.8)."""
from pathlib import Path

import pytest
import rclpy
from rclpy.context import Context
from rclpy.node import Node

from wmr_common.config import ros_parameters
from wmr_common.parameters import flatten

REPO = Path(__file__).resolve().parents[2]
FILES = sorted((REPO / 'config').glob('*.yaml'))


def rcl_values(path: Path) -> dict:
    """The parameters rcl's own YAML parser reads from a --params-file."""
    context = Context()
    rclpy.init(context=context, args=['--ros-args', '--params-file', str(path)])
    try:
        node = Node('config_reader', context=context)
        values = {name: p.value for name, p in node._parameter_overrides.items() if p.value is not None}
        node.destroy_node()
        return values
    finally:
        rclpy.shutdown(context=context)


def _typed(value):
    if hasattr(value, 'tolist'):
        value = value.tolist()
    if isinstance(value, (list, tuple)):
        return [(type(v), v) for v in value]
    return type(value), value


@pytest.mark.parametrize('path', FILES, ids=lambda p: p.name)
def test_pyyaml_and_rcl_read_the_same_types_and_values(path):
    python = flatten(ros_parameters(path))
    rcl = rcl_values(path)
    empty = {name for name, value in python.items() if value == []}   # rcl has no type for []: not set
    assert set(rcl) == set(python) - empty
    for name, value in rcl.items():
        assert _typed(value) == _typed(python[name]), name
