"""Dependencies point one way (docs/architecture.md): a module imports only its own package and the
packages below it. Parsed from the source with `ast`, so an import inside a function counts too."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
LAYERS = ('wmr_common', 'wmr_control', 'wmr_hw_bridge', 'wmr_sim_stub', 'wmr_bringup')   # bottom to top


def imported_packages(path: Path) -> set[str]:
    """The top-level names of every absolute import in a file."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text(encoding='utf-8'), str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name.split('.')[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split('.')[0])
    return names


def upward_imports(package: str) -> list[str]:
    rank = LAYERS.index(package)
    above = set(LAYERS[rank + 1:])
    return [f'{path.relative_to(REPO)} imports {name}'
            for path in sorted((REPO / package).rglob('*.py'))
            for name in sorted(imported_packages(path) & above)]


@pytest.mark.parametrize('package', LAYERS)
def test_no_package_imports_a_layer_above_it(package):
    assert upward_imports(package) == []


def test_the_check_sees_an_upward_import(tmp_path):
    module = tmp_path / 'bad.py'
    module.write_text('def f():\n    from wmr_bringup.cli import main\n    import wmr_sim_stub.plant\n')
    assert imported_packages(module) >= {'wmr_bringup', 'wmr_sim_stub'}


def test_every_package_of_the_tree_is_in_a_layer():
    packages = {path.parent.name for path in REPO.glob('wmr_*/__init__.py')}
    assert packages == set(LAYERS)
