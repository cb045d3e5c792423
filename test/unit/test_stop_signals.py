"""StopRequest: the first SIGINT/SIGTERM/SIGHUP is recorded, later ones change nothing, nothing is raised."""
import os
import signal

import pytest

from wmr_common.stop_signals import STOP_SIGNALS, StopRequest


@pytest.fixture
def saved_handlers():
    saved = {signum: signal.getsignal(signum) for signum in STOP_SIGNALS}
    yield
    for signum, handler in saved.items():
        signal.signal(signum, handler)


def test_the_first_signal_is_recorded_and_more_change_nothing(saved_handlers):
    stop = StopRequest()
    stop.install()
    assert not stop
    os.kill(os.getpid(), signal.SIGTERM)          # delivered before the next bytecode; no exception
    for _ in range(3):
        os.kill(os.getpid(), signal.SIGINT)
    assert stop and stop.signal == signal.SIGTERM


def test_after_the_stop_signals_are_ignored(saved_handlers):
    stop = StopRequest()
    stop.install()
    stop.ignore_from_now_on()
    os.kill(os.getpid(), signal.SIGINT)           # neither KeyboardInterrupt nor the default action
    assert not stop and all(signal.getsignal(s) is signal.SIG_IGN for s in STOP_SIGNALS)


def test_a_hangup_is_a_stop_request_unless_the_process_was_started_under_nohup(saved_handlers):
    stop = StopRequest()
    stop.install()
    os.kill(os.getpid(), signal.SIGHUP)           # the default action ended the process (exit 129)
    assert stop.signal == signal.SIGHUP
    signal.signal(signal.SIGHUP, signal.SIG_IGN)  # as nohup starts it
    stop = StopRequest()
    stop.install()
    os.kill(os.getpid(), signal.SIGHUP)
    assert not stop and signal.getsignal(signal.SIGHUP) is signal.SIG_IGN
