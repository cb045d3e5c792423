"""Every config value reads as the same value of the same type in PyYAML and in rcl (issue 9.8)."""
from pathlib import Path

import pytest
import rclpy
import yaml
from rclpy.context import Context
from rclpy.node import Node

from wmr_common.parameters import flatten

REPO = Path(__file__).resolve().parents[2]
FILES = sorted((REPO / 'config').glob('*.yaml'))


def sections(document: dict, namespace: str = '') -> dict[tuple[str, str], dict]:
    """{(namespace, node): flattened parameters} of a parameter file (`/**` read by a node `config_reader`)."""
    found = {}
    for key, section in document.items():
        if 'ros__parameters' in section:
            name = 'config_reader' if key == '/**' else key.lstrip('/')
            found[(namespace or '/', name)] = flatten(section['ros__parameters'])
        else:   # a namespace holding nodes
            found.update(sections(section, f'{namespace}/{key}'))
    return found


def rcl_values(path: Path, nodes: list[tuple[str, str]]) -> dict[tuple[str, str], dict]:
    """{(namespace, node): parameters} as rcl's own YAML parser reads them from a --params-file."""
    context = Context()
    rclpy.init(context=context, args=['--ros-args', '--params-file', str(path)])
    try:
        values = {}
        for namespace, name in nodes:
            node = Node(name, namespace=namespace, context=context)
            values[(namespace, name)] = {key: p.value for key, p in node._parameter_overrides.items() if p.value is not None}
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
    python_values = sections(yaml.safe_load(path.read_text(encoding='utf-8')))
    rcl = rcl_values(path, list(python_values))
    for node, python in python_values.items():
        empty = {name for name, value in python.items() if value == []}   # rcl has no type for []: not set
        assert set(rcl[node]) == set(python) - empty, node
        for name, value in rcl[node].items():
            assert _typed(value) == _typed(python[name]), (node, name)
