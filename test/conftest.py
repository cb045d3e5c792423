"""Test-wide ROS environment: localhost-only discovery, a ROS domain held under a lock, logs in build/.

Set before any test imports rclpy, so every node of the suite (in-process or in a child process,
which inherits the environment) stays on this machine and off other runs' graphs. The domain is
taken with wmr_common.ros_domain.claim_domain and held until pytest exits: an explicit
ROS_DOMAIN_ID is honoured (waiting while another run holds it), otherwise a free one is chosen,
so two `make test` at once on one machine get two domains (test_isolation.py shows it). A pytest
started inside such a run (test_colcon's `colcon test`) inherits the domain its parent holds
(WMR_ROS_DOMAIN_HELD) instead of waiting for the parent's lock.
"""
import os
import sys
from pathlib import Path

from hypothesis import settings

from wmr_common.ros_domain import claim_domain

REPO = Path(__file__).resolve().parent.parent
EXPLICIT_DOMAIN_WAIT_S = 1800.0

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


def pytest_report_header(config):
    return f'ROS domain {DOMAIN_ID} (held by {_HELD_BY})'
