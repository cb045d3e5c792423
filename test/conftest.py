"""Test-wide ROS environment: localhost-only discovery, a ROS domain held under a lock, logs in build/.

Set before any test imports rclpy, so every node of the suite (in-process or in a child process,
which inherits the environment) stays on this machine and off other runs' graphs. The domain is
taken with wmr_common.ros_domain.claim_domain and held until pytest exits: an explicit
ROS_DOMAIN_ID is honoured (waiting while another run holds it), otherwise a free one is chosen,
so two `make test` at once on one machine get two domains (test_isolation.py shows it).
"""
import os
import sys
from pathlib import Path

from wmr_common.ros_domain import claim_domain

REPO = Path(__file__).resolve().parent.parent
EXPLICIT_DOMAIN_WAIT_S = 1800.0

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
_explicit = os.environ.get('ROS_DOMAIN_ID', '').strip()
if _explicit:
    print(f'conftest: taking ROS domain {_explicit} (ROS_DOMAIN_ID; waits while another run holds it)',
          file=sys.stderr)
DOMAIN = claim_domain(int(_explicit) if _explicit else None, wait_s=EXPLICIT_DOMAIN_WAIT_S)
os.environ['ROS_DOMAIN_ID'] = str(DOMAIN.domain_id)
os.environ.setdefault('ROS_LOG_DIR', str(REPO / 'build' / 'ros_log'))
Path(os.environ['ROS_LOG_DIR']).mkdir(parents=True, exist_ok=True)


def pytest_report_header(config):
    return f'ROS domain {DOMAIN.domain_id} (held under {DOMAIN.domain_id}.lock until the run ends)'
