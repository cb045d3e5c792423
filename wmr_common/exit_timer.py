"""A process exit that needs neither Python nor the GIL: a POSIX timer whose expiry calls `_exit(code)`.

A teardown can hang in C code that holds the GIL: Fast DDS 2.14 (the PyPI wheels' middleware) can
livelock while it destroys a participant, its `set_listener(nullptr)` spinning on a mutex that a
discovery callback of a peer's departure waits for (docs/robot.md, "Stopping"). No Python thread runs
then, and faulthandler's watchdog, which needs no GIL, can only end the process with code 1. Here
`timer_create(SIGEV_THREAD)` has glibc start a thread of its own at expiry and call libc's `_exit`
with the timer's value as its argument: the exit code. Pure: ctypes and libc only, no rclpy.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import os

CLOCK_MONOTONIC = 1
SIGEV_THREAD = 2


class _SigEvent(ctypes.Structure):
    """struct sigevent of 64-bit Linux (glibc and musl: 64 bytes), the SIGEV_THREAD member of its union."""

    _fields_ = [('sigev_value', ctypes.c_void_p),              # union sigval: what the function is called with
                ('sigev_signo', ctypes.c_int),
                ('sigev_notify', ctypes.c_int),
                ('sigev_notify_function', ctypes.c_void_p),    # void (*)(union sigval)
                ('sigev_notify_attributes', ctypes.c_void_p),
                ('_padding', ctypes.c_int * 8)]


class _TimeSpec(ctypes.Structure):
    _fields_ = [('tv_sec', ctypes.c_long), ('tv_nsec', ctypes.c_long)]


class _ITimerSpec(ctypes.Structure):
    _fields_ = [('it_interval', _TimeSpec), ('it_value', _TimeSpec)]


def _timer_library(libc: ctypes.CDLL) -> ctypes.CDLL:
    """Where timer_create is: libc from glibc 2.34, librt before."""
    if hasattr(libc, 'timer_create'):
        return libc
    name = ctypes.util.find_library('rt')
    rt = ctypes.CDLL(name, use_errno=True) if name else None
    if rt is None or not hasattr(rt, 'timer_create'):
        raise OSError('no timer_create in this C library')
    return rt


class ExitTimer:
    """`_exit(code)` from a thread of glibc's `delay_s` after arm(), unless disarmed or the process ended."""

    def __init__(self) -> None:
        self._libc = ctypes.CDLL(None, use_errno=True)
        self._rt = _timer_library(self._libc)
        self._timer = ctypes.c_void_p()
        self._armed = False

    def arm(self, delay_s: float, code: int) -> None:
        if not (0 <= code <= 255 and delay_s > 0):
            raise ValueError(f'exit code must be in [0, 255] and the delay > 0, got {code!r}, {delay_s!r}')
        self.disarm()
        event = _SigEvent(sigev_value=code, sigev_notify=SIGEV_THREAD,
                          sigev_notify_function=ctypes.cast(self._libc._exit, ctypes.c_void_p))
        if self._rt.timer_create(CLOCK_MONOTONIC, ctypes.byref(event), ctypes.byref(self._timer)) != 0:
            raise OSError(ctypes.get_errno(), f'timer_create: {os.strerror(ctypes.get_errno())}')
        seconds = int(delay_s)
        expiry = _ITimerSpec(it_value=_TimeSpec(seconds, max(1, int((delay_s - seconds) * 1e9))))
        if self._rt.timer_settime(self._timer, 0, ctypes.byref(expiry), None) != 0:
            error = ctypes.get_errno()
            self._rt.timer_delete(self._timer)
            raise OSError(error, f'timer_settime: {os.strerror(error)}')
        self._armed = True

    def disarm(self) -> None:
        if self._armed:
            self._rt.timer_delete(self._timer)
            self._armed = False
