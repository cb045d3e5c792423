"""The repository's venv is an ament prefix (Makefile, PREFIX_MARK): with AMENT_PREFIX_PATH=.venv,
`ros2 run wmr <executable>` and `ros2 launch wmr <file>` find what they look for, as after a
`colcon build --symlink-install` (docs/robot.md, "In this repository's venv"). `make venv` makes it."""
import os
import subprocess
import sys
from pathlib import Path

import pytest
from ament_index_python.packages import get_package_prefix, get_package_share_directory
from launch_support import console_scripts

pytestmark = pytest.mark.integration
REPO = Path(__file__).resolve().parents[2]
VENV = Path(sys.prefix)


@pytest.fixture
def venv_prefix(monkeypatch):
    marker = VENV / 'share' / 'ament_index' / 'resource_index' / 'packages' / 'wmr'
    assert marker.is_file(), f'{marker} is missing: run `make venv`'
    monkeypatch.setenv('AMENT_PREFIX_PATH', str(VENV))


def test_the_index_finds_the_share_directory_with_the_checkouts_files(venv_prefix):
    share = Path(get_package_share_directory('wmr'))
    assert share == VENV / 'share' / 'wmr'
    assert (share / 'package.xml').read_text() == (REPO / 'package.xml').read_text()
    for folder, pattern in (('launch', '*.launch.py'), ('config', '*.yaml')):
        installed = sorted((share / folder).glob(pattern))   # files, not a linked folder: ros2 launch walks them
        assert [p.name for p in installed] == sorted(p.name for p in (REPO / folder).glob(pattern)), \
            f'{folder}: the venv links other files than the checkout has: run `make venv`'
        assert all(p.resolve() == REPO / folder / p.name for p in installed)


def test_every_console_script_is_where_ros2_run_looks_and_runs(venv_prefix):
    lib = Path(get_package_prefix('wmr')) / 'lib' / 'wmr'
    for name in console_scripts():
        assert os.access(lib / name, os.X_OK), f'{lib / name} is missing'
    refused = subprocess.run([str(lib / 'controller'), '--ros-args', '-p', 'gain_set:=paper'],
                             capture_output=True, text=True, timeout=60)
    assert refused.returncode == 2 and refused.stderr.startswith("error: gain set 'paper'"), refused.stderr
