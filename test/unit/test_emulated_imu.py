"""The emulated HWT901B delivers a cycle one transmission time after the moment its values are of
(docs/imu.md "Stamps"), and `mock_board --imu-link`'s (BoardImu) values are the plant's state at that
moment (docs/estimation.md §6.1), on a real pseudo-terminal.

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
from wmr_sim_stub.emulated_imu import EmulatedImu
from wmr_sim_stub.mock_board import BoardImu, MockBoard
from wmr_sim_stub.sensors import RobotSensorConfig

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


def transmitted_at(clock, port, moment_s: float) -> bytes:
    """The bytes on the host's port once a cycle begun at moment_s has been transmitted, after checking that
    none of it was there a moment before its transmission time had passed."""
    clock.now_s = moment_s + TRANSMISSION_S * (1 - 1e-3)
    clock.passes()
    assert received(port) == b'', f'the cycle of {moment_s} s arrived before its transmission time'
    clock.now_s = moment_s + TRANSMISSION_S * (1 + 1e-3)
    clock.passes()
    data = received(port)
    assert len(data) == 33, data.hex()                # the whole cycle, at once
    return data


def test_a_cycle_reaches_the_host_one_transmission_time_after_the_moment_of_its_values(tmp_path, clock):
    device = EmulatedImu(tmp_path / 'imu', rate_hz=100.0, content=BoardImu.CONTENT)
    try:
        port = serial.Serial(str(tmp_path / 'imu'), 115200, timeout=0)
        first = device.angular_velocity_rad_s                 # the values set, measured as the device starts at 100 s
        clock.passes()                                        # the first cycle has started
        with device.lock:
            device.angular_velocity_rad_s = second = (0.5, -0.25, 1.25)
        for cycle_start_s, values in ((100.0, first), (100.01, second)):
            clock.now_s = cycle_start_s
            clock.passes()
            assert gyro_of(transmitted_at(clock, port, cycle_start_s)) == pytest.approx(values, abs=GYRO_LSB_RAD_S)
        port.close()
    finally:
        device.stop()


def test_the_board_imu_sends_the_plant_s_latest_step_from_that_step_s_moment(tmp_path, clock):
    """BoardImu on the board's clock: the board loop services the board 0.4 ms into a plant step and gives
    the device the step (update); the cycle that starts then holds the plant's state of that step (the robot
    turning, slowing down) and reaches the host one transmission time after the step's moment. The device
    once transmitted from the cycle's start, 0.4 ms later here and 4-5 ms on the mock-hardware graph
    (docs/estimation.md §6.1)."""
    board_now_s = [100.0]   # the board loop's clock: the same time, read by the test's "loop" before the device's
    board = MockBoard(clock=lambda: board_now_s[0])           # boots at 100 s
    sim = board.firmware.sim
    sim.state = sim.state._replace(v=0.5, omega=2.0)
    exact = RobotSensorConfig(fix_rate_hz=0.0, gyro_noise_rad_s=0.0, gyro_bias_std_rad_s=0.0, gyro_scale_error=0.0,
                              gyro_bias_walk_rad_s_per_sqrt_s=0.0, mount_roll_rad=0.0, mount_pitch_rad=0.0)
    imu = BoardImu(tmp_path / 'imu', board, rate_hz=100.0, sensors=exact)
    try:
        port = serial.Serial(str(tmp_path / 'imu'), 115200, timeout=0)
        clock.passes()                                        # the first cycle: the plant at boot
        assert gyro_of(transmitted_at(clock, port, 100.0))[2] == pytest.approx(2.0, abs=GYRO_LSB_RAD_S)
        board_now_s[0] = 100.0104                             # 0.4 ms into the 11th step: the board loop's pass
        board.service()
        imu.update()
        clock.now_s = 100.0104                                # then the device's clock reaches it
        with board.lock:
            assert sim.t == pytest.approx(0.010)
            omega = sim.state.omega
        assert abs(omega - 2.0) > 20 * GYRO_LSB_RAD_S         # the plant has moved on since the first cycle
        clock.passes()                                        # the second cycle starts
        assert gyro_of(transmitted_at(clock, port, 100.010))[2] == pytest.approx(omega, abs=GYRO_LSB_RAD_S)
        port.close()
    finally:
        imu.stop()
