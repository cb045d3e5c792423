"""Fixtures of the launch tests (test_launch_files.py, test_mock_hardware_graph.py): an install prefix
laid out as colcon installs the package, and the stand-in of the launch API (test/launch_standin)."""
import importlib
import os
import sys

import pytest
from launch_support import REPO, console_scripts

STANDIN = REPO / 'test' / 'launch_standin'


@pytest.fixture(scope='module')
def prefix(tmp_path_factory):
    """An install prefix as colcon lays it out, first on AMENT_PREFIX_PATH; its executables run this venv's Python."""
    root = tmp_path_factory.mktemp('install')
    index = root / 'share' / 'ament_index' / 'resource_index' / 'packages'
    index.mkdir(parents=True)
    (index / 'wmr').touch()
    share = root / 'share' / 'wmr'
    share.mkdir()
    for name in ('config', 'launch', 'package.xml'):
        (share / name).symlink_to(REPO / name)
    lib = root / 'lib' / 'wmr'
    lib.mkdir(parents=True)
    for name, target in console_scripts().items():
        module, function = target.split(':')
        script = lib / name
        script.write_text(f'#!{sys.executable}\nimport sys\nfrom {module} import {function}\nsys.exit({function}())\n')
        script.chmod(0o755)
    prefixes = [str(root), os.environ.get('AMENT_PREFIX_PATH')]   # first, as install/setup.bash puts it
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv('AMENT_PREFIX_PATH', os.pathsep.join(filter(None, prefixes)))
        yield root


@pytest.fixture(scope='module')
def standin():
    """The stand-in `launch` / `launch_ros` on sys.path for this module only."""
    sys.path.insert(0, str(STANDIN))
    try:
        yield importlib.import_module('standin')
    finally:
        sys.path.remove(str(STANDIN))
        for name in [n for n in sys.modules if n.split('.')[0] in ('launch', 'launch_ros', 'standin')]:
            del sys.modules[name]


@pytest.fixture
def launch(prefix, standin):
    """launch('sim', record='true') -> the stand-in's context after executing share/wmr/launch/sim.launch.py."""
    def run(name: str, **arguments: str):
        return standin.evaluate(prefix / 'share' / 'wmr' / 'launch' / f'{name}.launch.py', arguments)
    return run
