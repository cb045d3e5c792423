"""test/conftest.py's bound on each test phase: a hang, even one in C code holding the GIL, ends the run
within the bound with every thread's stack and HANG_EXIT_CODE, never stalls it (a CI run once hung 12 min
in a teardown until killed); a phase within its bound is untouched."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

TEST_DIR = Path(__file__).resolve().parent.parent
HANG_EXIT_CODE = 3   # test/conftest.py's (a module named conftest is not importable here: integration/ has one too)

SCRATCH = '''
import ctypes

import pytest


def hang_holding_the_gil():
    ctypes.PyDLL(None).sleep(60)    # C code that keeps the GIL: no Python thread, no signal handler runs


@pytest.fixture
def hangs_in_teardown():
    yield
    {teardown}


@pytest.mark.hang_bound_s(1.0, teardown=1.0)
def test_scratch(hangs_in_teardown):
    {call}
'''


def run_scratch(tmp_path: Path, call: str = 'pass', teardown: str = 'pass') -> subprocess.CompletedProcess:
    """A pytest run of one scratch test with the suite's conftest as a plugin; its marker bounds each phase at 1 s."""
    (tmp_path / 'test_scratch.py').write_text(SCRATCH.format(call=call, teardown=teardown))
    env = {**os.environ, 'PYTHONPATH': os.pathsep.join(filter(None, [str(TEST_DIR), os.environ.get('PYTHONPATH')]))}
    return subprocess.run([sys.executable, '-m', 'pytest', '-p', 'conftest', '-p', 'no:cacheprovider', '-q',
                           '-W', 'ignore::pytest.PytestUnknownMarkWarning', 'test_scratch.py'],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=50)


@pytest.mark.parametrize('phase', ['call', 'teardown'])
def test_a_hang_holding_the_gil_ends_the_run_with_the_stacks(tmp_path, phase):
    result = run_scratch(tmp_path, **{phase: 'hang_holding_the_gil()'})
    assert result.returncode == HANG_EXIT_CODE, result.stdout + result.stderr
    assert 'Timeout (0:00:01)!' in result.stderr and 'in hang_holding_the_gil' in result.stderr, result.stderr
    frame = 'in test_scratch' if phase == 'call' else 'in hangs_in_teardown'
    assert frame in result.stderr, result.stderr


def test_a_phase_within_its_bound_passes_untouched(tmp_path):
    result = run_scratch(tmp_path, call='import time; time.sleep(1.5 / 3)')
    assert result.returncode == 0 and '1 passed' in result.stdout, result.stdout + result.stderr
    assert 'Timeout' not in result.stderr
