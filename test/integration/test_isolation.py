"""Two test sessions at once on one machine take two ROS domains and cannot see each other.

This is what makes `make test` safe to run twice at once: test/conftest.py takes its domain under a
lock (wmr_common.ros_domain). Each session here runs isolation_probe.py, which fails as soon as it
sees a node or publisher it did not make; both run with no ROS_DOMAIN_ID, as `make test` does.
"""
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.integration
HERE = Path(__file__).resolve().parent


def test_two_sessions_at_once_get_different_domains_and_see_no_one_else(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != 'ROS_DOMAIN_ID'}
    command = [sys.executable, '-m', 'pytest', '-q', '-p', 'no:cacheprovider', str(HERE / 'isolation_probe.py')]
    reports = [tmp_path / f'domain-{i}' for i in range(2)]
    sessions = [subprocess.Popen(command, cwd=HERE.parents[1], env={**env, 'PROBE_S': '4', 'PROBE_REPORT': str(report)},
                                 stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True) for report in reports]
    outputs = [session.communicate(timeout=180)[0] for session in sessions]
    for session, output in zip(sessions, outputs):
        assert session.returncode == 0, output
    domains = {report.read_text() for report in reports}
    assert len(domains) == 2, domains
    assert os.environ['ROS_DOMAIN_ID'] not in domains     # nor this session's
