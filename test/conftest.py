"""Test-wide ROS environment: localhost-only discovery, a ROS domain held under a lock, logs in build/.

Set before any test imports rclpy, so every node of the suite (in-process or in a child process,
which inherits the environment) stays on this machine and off other runs' graphs. The domain is
taken with wmr_common.ros_domain.claim_domain and held until pytest exits: an explicit
ROS_DOMAIN_ID is honoured (waiting while another run holds it), otherwise a free one is chosen,
so two `make test` at once on one machine get two domains (test_isolation.py shows it). A pytest
started inside such a run (test_colcon's `colcon test`) inherits the domain its parent holds
(WMR_ROS_DOMAIN_HELD) instead of waiting for the parent's lock.

No test can stall a run: each phase of a test (setup, call, teardown) is bounded, by default
HANG_BOUND_S for setup and call and TEARDOWN_BOUND_S for teardown, or as a `hang_bound_s(seconds,
teardown=seconds)` marker says for a test whose own waits add up to more. At the bound faulthandler
prints every thread's stack to the run's stderr (the test's frames among the main thread's) and,
STACKS_TO_EXIT_S later, a POSIX timer (wmr_common/exit_timer.py) ends pytest with HANG_EXIT_CODE.
Both need no GIL: a teardown once hung 12 min in rclpy's EventsExecutor.shutdown with the GIL held
(test/support.py, ros_executor). A bound is a hang guard, never a timing figure: it sits above the
test's own timeouts, which report first when they can (test/unit/test_hang_bound.py shows both ends).
"""
import faulthandler
import os
import sys
from contextlib import contextmanager
from pathlib import Path

import pytest
from hypothesis import settings

from wmr_common.exit_timer import ExitTimer
from wmr_common.ros_domain import claim_domain

REPO = Path(__file__).resolve().parent.parent
EXPLICIT_DOMAIN_WAIT_S = 1800.0
HANG_BOUND_S = 300.0        # a test's setup or call (the longest pass in about a minute under load)
TEARDOWN_BOUND_S = 120.0    # a test's teardown: nodes, executor and context destroyed, processes stopped
STACKS_TO_EXIT_S = 2.0      # from the stacks to the exit: time to write them
HANG_EXIT_CODE = 3          # pytest's own code for an internal error: not a test's failure, the run's

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
_explicit = os.environ.get('ROS_DOMAIN_ID', '').strip()
if _explicit:
    print(f'conftest: taking ROS domain {_explicit} (ROS_DOMAIN_ID; waits while another run holds it)',
          file=sys.stderr)
if _explicit and os.environ.get('WMR_ROS_DOMAIN_HELD') == _explicit:
    DOMAIN_ID, _HELD_BY = int(_explicit), 'the parent run'     # the parent holds the lock until it ends
else:
    _lock = claim_domain(int(_explicit) if _explicit else None, wait_s=EXPLICIT_DOMAIN_WAIT_S)
    DOMAIN_ID, _HELD_BY = _lock.domain_id, f'{_lock.domain_id}.lock until the run ends'
os.environ['ROS_DOMAIN_ID'] = os.environ['WMR_ROS_DOMAIN_HELD'] = str(DOMAIN_ID)
os.environ.setdefault('ROS_LOG_DIR', str(REPO / 'build' / 'ros_log'))
Path(os.environ['ROS_LOG_DIR']).mkdir(parents=True, exist_ok=True)


# Hypothesis' default 200 ms deadline per example is a wall-clock assertion: on a shared, loaded 2-core
# machine an example can take longer (test_rbf failed so once). Never a timed assertion in the suite.
settings.register_profile('wmr', deadline=None)
settings.load_profile('wmr')


_stacks_fd: int | None = None   # the run's stderr as it was before capture: faulthandler writes there


@pytest.hookimpl(trylast=True)
def pytest_configure(config):
    global _stacks_fd
    _stacks_fd = os.dup(sys.__stderr__.fileno())


@contextmanager
def _bounded(item, phase: str):
    """The phase of `item` ends within its bound, or the run ends with every thread's stack and HANG_EXIT_CODE."""
    marker = item.get_closest_marker('hang_bound_s')
    if phase == 'teardown':
        bound_s = float(marker.kwargs.get('teardown', TEARDOWN_BOUND_S)) if marker else TEARDOWN_BOUND_S
    else:
        bound_s = float(marker.args[0]) if marker and marker.args else HANG_BOUND_S
    try:
        timer = ExitTimer()
        timer.arm(bound_s + STACKS_TO_EXIT_S, HANG_EXIT_CODE)
    except OSError:   # no POSIX timer here: faulthandler ends the run itself, with code 1
        timer = None
    faulthandler.dump_traceback_later(bound_s, exit=timer is None, file=_stacks_fd)
    try:
        yield
    finally:
        faulthandler.cancel_dump_traceback_later()
        if timer is not None:
            timer.disarm()


@pytest.hookimpl(wrapper=True)
def pytest_runtest_setup(item):
    with _bounded(item, 'setup'):
        return (yield)


@pytest.hookimpl(wrapper=True)
def pytest_runtest_call(item):
    with _bounded(item, 'call'):
        return (yield)


@pytest.hookimpl(wrapper=True)
def pytest_runtest_teardown(item, nextitem):
    with _bounded(item, 'teardown'):
        return (yield)


def pytest_report_header(config):
    return f'ROS domain {DOMAIN_ID} (held by {_HELD_BY})'
