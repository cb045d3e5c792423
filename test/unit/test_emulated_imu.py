"""The emulated HWT901B of `mock_board --imu-link` (BoardImu) delivers a cycle one transmission time after
the moment its values are of (docs/imu.md "Stamps", docs/estimation.md §6.1), on a real pseudo-terminal.

The emulator's clock is a stepped one (the test sets the time, the device thread reads it): a cycle is
measured when it starts, nothing of it is on the host's port a moment before its transmission time at the
baud has passed, and once it has, the whole cycle is there with the values of its start, not the values
set since.
"""
from __future__ import annotations

import select
import time
from types import SimpleNamespace

import pytest
import serial

from support import wait_until
from wmr_hw_bridge.wit_protocol import AngularVelocity, WitParser, decode_frame
from wmr_sim_stub import emulated_imu
from wmr_sim_stub.mock_board import BoardImu, MockBoard

TRANSMISSION_S = 3 * 11 * 10 / 115200   # acceleration, angular rate, angle: 33 bytes of 10 bits at 115200 baud
GYRO_LSB_RAD_S = 2000 / 32768 * 3.141592653589793 / 180   # the angular-rate frame's resolution


class SteppedClock:
    """time.monotonic for the emulator's thread, set by the test; counts the thread's reads."""

    def __init__(self, now_s: float) -> None:
        self.now_s, self.reads = now_s, 0

    def monotonic(self) -> float:
        self.reads += 1
        return self.now_s

    def passes(self, count: int = 3) -> None:
        """Wait until the device thread has gone round its loop `count` more times at the time set."""
        start = self.reads
        assert wait_until(lambda: self.reads >= start + count, timeout_s=10), 'the device thread stopped'


def received(port: serial.Serial) -> bytes:
    data = b''
    while select.select([port.fileno()], [], [], 0.05)[0]:
        data += port.read(4096)
    return data


def gyro_of(data: bytes) -> tuple:
    rates = [r for r in map(decode_frame, WitParser().feed(data)) if isinstance(r, AngularVelocity)]
    assert len(rates) == 1, data.hex()
    return rates[0].x_rad_s, rates[0].y_rad_s, rates[0].z_rad_s


@pytest.fixture
def clock(monkeypatch):
    stepped = SteppedClock(100.0)
    monkeypatch.setattr(emulated_imu, 'time', SimpleNamespace(monotonic=stepped.monotonic, sleep=time.sleep))
    return stepped


def test_a_cycle_reaches_the_host_one_transmission_time_after_the_moment_of_its_values(tmp_path, clock):
    imu = BoardImu(tmp_path / 'imu', MockBoard(), rate_hz=100.0)
    device = imu.device
    try:
        port = serial.Serial(str(tmp_path / 'imu'), 115200, timeout=0)
        first = device.angular_velocity_rad_s                 # the plant's, measured as the device starts at 100 s
        clock.passes()                                        # the first cycle has started
        with device.lock:
            device.angular_velocity_rad_s = second = (0.5, -0.25, 1.25)
        for cycle_start_s, values in ((100.0, first), (100.01, second)):
            clock.now_s = cycle_start_s
            clock.passes()
            clock.now_s = cycle_start_s + TRANSMISSION_S * (1 - 1e-3)
            clock.passes()
            assert received(port) == b'', f'the cycle of {cycle_start_s} s arrived before its transmission time'
            clock.now_s = cycle_start_s + TRANSMISSION_S * (1 + 1e-3)
            clock.passes()
            data = received(port)
            assert len(data) == 33, data.hex()                # the whole cycle, at once
            assert gyro_of(data) == pytest.approx(values, abs=GYRO_LSB_RAD_S)
        port.close()
    finally:
        imu.stop()
