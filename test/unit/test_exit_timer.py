"""wmr_common.exit_timer: a process exit from a thread of glibc's, with the GIL held by a hung main thread."""
from __future__ import annotations

import subprocess
import sys

import pytest

from wmr_common.exit_timer import ExitTimer

PROBE = '''
import ctypes, sys
from wmr_common.exit_timer import ExitTimer
timer = ExitTimer()
timer.arm(0.2, 0)
timer.arm(0.3, {code})   # arming again replaces the first expiry
{disarm}
print('armed', flush=True)
ctypes.PyDLL(None).usleep(1_500_000)   # C code that keeps the GIL: no Python thread could run
print('slept', flush=True)
'''


@pytest.mark.parametrize('code', [0, 7])
def test_the_timer_ends_a_process_whose_main_thread_holds_the_gil(code):
    done = subprocess.run([sys.executable, '-c', PROBE.format(code=code, disarm='')], capture_output=True,
                          text=True, timeout=30)
    assert (done.returncode, done.stdout) == (code, 'armed\n'), done.stderr


def test_a_disarmed_timer_lets_the_process_go_on():
    done = subprocess.run([sys.executable, '-c', PROBE.format(code=7, disarm='timer.disarm()')],
                          capture_output=True, text=True, timeout=30)
    assert (done.returncode, done.stdout) == (0, 'armed\nslept\n'), done.stderr


@pytest.mark.parametrize('delay_s, code', [(0.0, 0), (-1.0, 0), (1.0, 256), (1.0, -1)])
def test_a_bad_delay_or_exit_code_is_refused(delay_s, code):
    with pytest.raises(ValueError):
        ExitTimer().arm(delay_s, code)
