"""colcon builds the package into the layout `ros2 run` / `ros2 launch` use, and `colcon test` works.

Everything is built into scratch trees (cwd, build, install and log under tmp; never the repository's
build/ or install/) with the venv's colcon (requirements.txt: colcon-common-extensions,
docs/toolchain.md §5). `colcon test` is checked on a scratch package made of this package's metadata
(package.xml, setup.py, setup.cfg, resource/) with one passing and one failing test, and for the
repository only by collection: running the whole suite a second time would double CI's time.
"""
import configparser
import os
import re
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from support import ros_executor, spin_until
from trajectory_msgs.msg import MultiDOFJointTrajectory

# colcon build (its own timeout: 600 s) sets the module up; colcon test and pytest --collect-only take up to 900 s
pytestmark = [pytest.mark.integration, pytest.mark.hang_bound_s(1200)]
REPO = Path(__file__).resolve().parents[2]
VENV = Path(sys.prefix)
COLCON = Path(sys.executable).parent / 'colcon'
NAMESPACE = '/colcon_check'


def colcon(cwd: Path, *args: str) -> subprocess.CompletedProcess:
    """Run the venv's colcon in `cwd` (its log/ goes there), ~/.colcon settings ignored."""
    if not COLCON.is_file():
        pytest.fail(f'{COLCON} is missing: the venv needs colcon-common-extensions (requirements.txt)')
    env = {**os.environ, 'AMENT_PREFIX_PATH': str(VENV), 'COLCON_HOME': str(cwd / 'colcon_home')}
    return subprocess.run([str(COLCON), *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=600)


def build(workspace: Path, source: Path, *options: str) -> Path:
    workspace.mkdir(parents=True, exist_ok=True)
    result = colcon(workspace, 'build', '--base-paths', str(source), '--build-base', str(workspace / 'build'),
                    '--install-base', str(workspace / 'install'), *options)
    assert result.returncode == 0, result.stdout + result.stderr
    return workspace / 'install'


def sourced(workspace: Path, command: str) -> list[str]:
    """bash running `command` in the sourced install tree, the venv's prefix first on AMENT_PREFIX_PATH."""
    return ['bash', '-c', f'export AMENT_PREFIX_PATH={VENV}; source install/setup.bash; {command}']


def installed_python(workspace: Path, code: str) -> str:
    result = subprocess.run(sourced(workspace, f'exec {sys.executable} -c "{code}"'), cwd=workspace,
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    return result.stdout.strip()


@pytest.fixture(scope='module')
def workspace(tmp_path_factory) -> Path:
    """The package built by `colcon build` (a normal install) into a scratch workspace."""
    workspace = tmp_path_factory.mktemp('colcon')
    build(workspace, REPO)
    return workspace


def test_the_install_tree_has_the_layout_ros2_run_and_ros2_launch_use(workspace):
    prefix = workspace / 'install' / 'wmr'
    share = prefix / 'share' / 'wmr'
    assert (prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' / 'wmr').is_file()
    assert (share / 'package.xml').read_text() == (REPO / 'package.xml').read_text()
    for folder, pattern in (('launch', '*.launch.py'), ('config', '*.yaml')):
        installed = sorted(p.name for p in (share / folder).glob(pattern))
        assert installed and installed == sorted(p.name for p in (REPO / folder).glob(pattern)), folder
    [egg_info] = (prefix / 'lib').glob('python3*/site-packages/wmr-*.egg-info')
    entry_points = configparser.ConfigParser()
    entry_points.read(egg_info / 'entry_points.txt')
    scripts = list(entry_points['console_scripts'])
    assert {'sim_stub', 'controller', 'trajectory_publisher', 'hw_bridge', 'imu_driver', 'recorder'} <= set(scripts)
    for name in scripts:
        executable = prefix / 'lib' / 'wmr' / name
        assert os.access(executable, os.X_OK), f'{executable} is missing or not executable'
        shebang = executable.read_text().splitlines()[0]
        # runs this venv's Python: colcon may name it python3.12 where sys.executable says python
        assert shebang.startswith('#!') and Path(shebang[2:]).resolve() == Path(sys.executable).resolve(), shebang
        assert Path(shebang[2:]).parent == Path(sys.executable).parent, shebang


def test_the_installed_package_reads_the_installed_configuration(workspace):
    """A normal install imports the installed copy, which finds share/wmr/config (not the source tree)."""
    config = workspace / 'install' / 'wmr' / 'share' / 'wmr' / 'config'
    robot = config / 'robot.yaml'
    robot.write_text(robot.read_text().replace('torque_limit_nm: 2.5 ', 'torque_limit_nm: 2.25'))
    module, path, limit = installed_python(workspace, (
        'import wmr_control; from wmr_common.config import config_file; from wmr_control.model import load_robot_params; '
        "print(wmr_control.__file__); print(config_file('robot.yaml')); print(load_robot_params().torque_limit_nm)"
    )).splitlines()
    assert Path(module).is_relative_to(workspace / 'install')
    assert Path(path) == robot
    assert float(limit) == 2.25


def test_an_installed_node_runs_from_the_sourced_tree_and_publishes(workspace):
    """trajectory_publisher from install/wmr/lib/wmr, in a namespace, on the installed corridor file
    (rewritten here to one 3 m leg, so the reference shows which file it read)."""
    corridor = workspace / 'install' / 'wmr' / 'share' / 'wmr' / 'config' / 'waypoints_corridor.yaml'
    corridor.write_text('/**:\n  ros__parameters:\n    waypoints: [0.0, 0.0, 3.0, 0.0]\n')
    received, statuses = [], []
    with ros_executor() as executor:
        listener = Node('colcon_listener', context=executor.context)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        listener.create_subscription(MultiDOFJointTrajectory, f'{NAMESPACE}/trajectory', received.append, latched)
        listener.create_subscription(DiagnosticArray, f'{NAMESPACE}/diagnostics', statuses.append, QoSProfile(depth=10))
        executor.add_node(listener)
        process = subprocess.Popen(sourced(workspace, (
            f'exec install/wmr/lib/wmr/trajectory_publisher --ros-args -r __ns:={NAMESPACE} -p trajectory:=corridor')),
            cwd=workspace, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        try:   # its diagnostics come from a timer: then it spins, and SIGINT is a clean stop
            spin_until(executor, lambda: (received and statuses) or process.poll() is not None, timeout_s=30)
        finally:
            process.send_signal(signal.SIGINT)
            output = process.communicate(timeout=15)[0]
    assert received, f'nothing on {NAMESPACE}/trajectory; the node said:\n{output}'
    end = received[0].points[-1].transforms[0].translation
    assert (end.x, end.y) == pytest.approx((3.0, 0.0), abs=1e-9)
    assert process.returncode == 0, output


def test_a_symlink_install_links_the_share_directory_to_the_source_tree(tmp_path):
    """With --symlink-install the share files are links into the repository, and the package imports
    from it, so config_file() answers the source tree's config/ (the same files): edits need no rebuild."""
    build(tmp_path, REPO, '--symlink-install')
    share = tmp_path / 'install' / 'wmr' / 'share' / 'wmr'
    for relative in ('config/robot.yaml', 'launch/robot.launch.py', 'package.xml'):
        assert (share / relative).is_symlink() and (share / relative).resolve() == REPO / relative
    assert os.access(tmp_path / 'install' / 'wmr' / 'lib' / 'wmr' / 'controller', os.X_OK)
    lookup = installed_python(tmp_path, "from wmr_common.config import config_file; print(config_file('robot.yaml'))")
    assert Path(lookup) == REPO / 'config' / 'robot.yaml'


def scratch_package(root: Path, tests: str) -> Path:
    """This package's metadata (package.xml, setup.py, setup.cfg, resource/) with `tests` as its suite."""
    package = root / 'wmr'
    (package / 'test').mkdir(parents=True)
    for name in ('package.xml', 'setup.py', 'setup.cfg'):
        shutil.copy(REPO / name, package / name)
    shutil.copytree(REPO / 'resource', package / 'resource')
    (package / 'test' / 'test_scratch.py').write_text(tests)
    return package


def colcon_test(workspace: Path, source: Path, *options: str) -> subprocess.CompletedProcess:
    return colcon(workspace, 'test', '--base-paths', str(source), '--build-base', str(workspace / 'build'),
                  '--install-base', str(workspace / 'install'), *options)


def test_colcon_test_fails_on_a_failing_test_and_passes_on_passing_ones(tmp_path):
    passing = 'def test_sum():\n    assert sum([1, 2]) == 3\n'
    failing = 'def test_wrong_sum():\n    assert sum([1, 2]) == 4\n'
    package = scratch_package(tmp_path / 'src', passing + '\n\n' + failing)
    build(tmp_path, package)
    failed = colcon_test(tmp_path, package, '--return-code-on-test-failure')
    results = colcon(tmp_path, 'test-result', '--test-result-base', str(tmp_path / 'build'))
    assert failed.returncode == 1, failed.stdout + failed.stderr
    assert '2 tests, 0 errors, 1 failure' in results.stdout, results.stdout    # pytest ran them, not unittest

    (package / 'test' / 'test_scratch.py').write_text(passing)
    passed = colcon_test(tmp_path, package, '--return-code-on-test-failure')
    results = colcon(tmp_path, 'test-result', '--test-result-base', str(tmp_path / 'build'))
    assert passed.returncode == 0, passed.stdout + passed.stderr
    assert '1 test, 0 errors, 0 failures' in results.stdout, results.stdout


def test_colcon_test_runs_the_projects_suite(workspace):
    """colcon test on the repository collects the very suite `make test` runs (collection only)."""
    result = colcon_test(workspace, REPO, '--event-handlers', 'console_direct+',
                         '--pytest-args', ' --collect-only', ' -q')   # (leading blanks: colcon's argparse)
    by_colcon = re.findall(r'^(\d+) tests collected', result.stdout, re.MULTILINE)
    direct = subprocess.run([sys.executable, '-m', 'pytest', '--collect-only', '-q', '-p', 'no:cacheprovider'],
                            cwd=REPO, capture_output=True, text=True, timeout=300)
    by_pytest = re.findall(r'^(\d+) tests collected', direct.stdout, re.MULTILINE)
    assert by_pytest and by_colcon == by_pytest, result.stdout[-2000:] + direct.stdout[-2000:]
    assert int(by_pytest[0]) > 100
