"""hw_bridge (unchanged) against the firmware image on the emulated board, over a real pseudo-terminal
in real time (docs/firmware.md "Emulation"): `firmware/run_emulated` is a drop-in for mock_board; the
bridge handshakes, configures, arms only on a fresh command and streams telemetry at the configured
rate; the firmware's watchdog stops the motors 200 ms (board time) after the bridge is SIGKILLed; the
e-stop latches until reset_estop. The helpers are test_hw_bridge's: the same tests, another board."""
import os
import signal
import subprocess
import sys
import threading
import time
from types import SimpleNamespace

import pytest
from firmware_support import FIRMWARE, build_firmware
from support import ros_executor
from test_hw_bridge import Probe, call_reset, connected, drive, drive_until, spin_for

from wmr_hw_bridge.framing import FrameDecoder
from wmr_hw_bridge.messages import Hello, Ping, StatusFlag, Telemetry, decode_message, encode_message

pytestmark = pytest.mark.integration
LINK = 'usb-wmr_motor_board-if00'


class EmulatedBoardProcess:
    """`firmware/run_emulated` as a child process (its own interpreter: the emulator's peripheral hooks
    would fight the test's executor for the GIL), its board events read from its output."""

    def __init__(self, link, *args: str) -> None:
        build_firmware()
        self.child = subprocess.Popen([str(FIRMWARE / 'run_emulated'), '--link', str(link), *args],
                                      stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                      env={**os.environ, 'PYTHON': sys.executable})
        self.path = self.child.stdout.readline().strip()
        self.lines: list[str] = []
        self._reader = threading.Thread(target=lambda: self.lines.extend(iter(self.child.stdout.readline, '')),
                                        daemon=True)
        self._reader.start()

    def events(self, kind: str) -> list[tuple[float, str]]:
        """(board time, detail) of each `<t> <kind> <detail>` line so far."""
        found = []
        for line in list(self.lines):
            t, _, rest = line.strip().partition(' ')
            name, _, detail = rest.partition(' ')
            if name == kind:
                found.append((float(t), detail))
        return found

    def stop(self) -> str:
        if self.child.poll() is None:
            self.child.send_signal(signal.SIGTERM)
            try:
                self.child.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.child.kill()
                self.child.wait(timeout=10)
        self._reader.join(timeout=5)
        return ''.join(self.lines)


def emulated_rig(tmp_path, *board_args: str, **params):
    """The firmware (run_emulated, a child process), hw_bridge and a probe on one executor, connected."""
    return connected(EmulatedBoardProcess(tmp_path / LINK, *board_args), ready_timeout_s=20, **params)


def armed(r) -> bool:
    """The firmware drives the bridges' enables (its pins, as the emulator sees them)."""
    return len(r.board.events('armed')) > len(r.board.events('disarmed'))


def test_run_emulated_is_a_drop_in_for_mock_board(tmp_path):
    link = tmp_path / LINK
    board = EmulatedBoardProcess(link, '--scenario', 'friction')
    try:
        assert board.path == str(link)   # first line: the path, like mock_board
        assert os.path.realpath(link).startswith('/dev/pts/')
        fd = os.open(link, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        decoder, messages = FrameDecoder(), []
        os.write(fd, b'\x00' + encode_message(Ping(), 0))
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and sum(isinstance(m, Telemetry) for m in messages) < 20:
            time.sleep(0.02)
            try:
                messages += [decode_message(f) for f in decoder.feed(os.read(fd, 4096))]
            except BlockingIOError:
                pass
        os.close(fd)
        assert any(isinstance(m, Hello) and m.protocol_version == 1 for m in messages)
        assert sum(isinstance(m, Telemetry) for m in messages) >= 20 and decoder.counters.crc_errors == 0
    finally:
        out = board.stop()
    assert board.child.returncode == 0 and ' exit tx_frames ' in out.splitlines()[-1]
    bad = subprocess.run([str(FIRMWARE / 'run_emulated'), '--elf', str(tmp_path / 'missing.elf')],
                         capture_output=True, text=True, env={**os.environ, 'PYTHON': sys.executable})
    assert bad.returncode == 2 and bad.stdout.startswith('error: no firmware image')


def test_hw_bridge_configures_arms_on_a_fresh_command_and_streams_telemetry(tmp_path):
    with emulated_rig(tmp_path, telemetry_hz=500) as r:
        spin_for(r.executor, 0.3)
        assert not armed(r) and not r.bridge.core.last_telemetry.flags & StatusFlag.ARMED   # no command yet: off
        assert r.board.events('configured')[-1][1] == 'TORQUE, watchdog 200 ms, telemetry 500 Hz'
        assert drive_until(r, (0.6, 0.6), lambda: armed(r), timeout_s=5)
        core = r.bridge.core
        telemetry_before, board_before_us = core.counters.telemetry, core.last_telemetry.timestamp_us
        joints_before = len(r.probe.joints)
        drive(r, (0.6, 0.6), 1.0)
        # the measured effort (k_t·G·I, the firmware's current) is the torque asked, in torque mode
        # (median over the drive: on an overloaded machine a late command is stale and zeroed meanwhile)
        efforts = sorted(tuple(j.effort) for j in r.probe.joints[joints_before:] if any(j.effort))
        assert len(efforts) >= 5 and efforts[len(efforts) // 2] == pytest.approx((0.6, 0.6), abs=0.05)
        assert r.probe.odom[-1].twist.twist.linear.x > 0.1   # forward: both encoders the right way round
        frames = core.counters.telemetry - telemetry_before
        board_s = (core.last_telemetry.timestamp_us - board_before_us) * 1e-6
        print(f'\ntelemetry: {frames} frames in {board_s:.3f} s of board time')
        # the configured rate in board time; fewer frames only where the emulator skipped CPU time on an
        # overloaded machine (the exact rate on injected time: test_firmware_conformance)
        assert 0.7 * 500 <= frames / board_s <= 1.01 * 500
        assert r.bridge.link.state().framing.crc_errors == 0


def test_killing_the_bridge_lets_the_firmware_watchdog_stop_the_motors_after_200_ms(tmp_path):
    board = EmulatedBoardProcess(tmp_path / LINK)
    child = subprocess.Popen([sys.executable, '-m', 'wmr_hw_bridge.bridge_node', '--ros-args',
                              '-p', f'device:={board.path}'], env=dict(os.environ),
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        with ros_executor() as executor:
            probe = Probe(executor.context)
            executor.add_node(probe)
            r = SimpleNamespace(executor=executor, probe=probe, board=board)
            assert drive_until(r, (0.75, 0.75), lambda: armed(r), timeout_s=30), 'the bridge never drove the board'
            drive(r, (0.75, 0.75), 0.3)
            # kill it while the board is armed (under load the bridge disarms on a stale command or a
            # telemetry gap, and a disarmed board has no watchdog to run)
            assert drive_until(r, (0.75, 0.75), lambda: armed(r), timeout_s=10)
            child.kill()
            child.wait(timeout=10)
            assert drive_until(r, (0.75, 0.75), lambda: board.events('watchdog_trip'), timeout_s=5), \
                'the firmware watchdog never fired'
            spin_for(executor, 0.2)
    finally:
        if child.poll() is None:
            child.kill()
            child.wait(timeout=10)
        board.stop()
    ((trip_s, detail),) = board.events('watchdog_trip')
    last_command_s = float(detail.split(' at ')[1].split()[0])
    silence_s = trip_s - last_command_s
    print(f'\nfirmware watchdog stopped the motors {silence_s * 1e3:.2f} ms (board time) after the last command')
    skips = [(t, float(detail.split()[0])) for t, detail in board.events('cpu_skip')
             if t < trip_s and t + float(detail.split()[0]) > last_command_s]
    if skips and not 0.18 <= silence_s <= 0.22:
        # the emulator fell behind real time inside the watchdog's interval: the firmware ran one pass per
        # 40 ms there (RealTimeBoard), so the trip's timing says nothing about the firmware
        pytest.xfail(f'the watchdog tripped after {silence_s * 1e3:.1f} ms, but the emulator skipped firmware '
                     f'execution within that interval (board time [s], skipped [s]: {skips[:3]})')
    assert 0.18 <= silence_s <= 0.22, ''.join(board.lines)   # 200 ms ± 10 % (measured: 199.8-200.6)
    (disarmed_s, _), = [e for e in board.events('disarmed') if e[0] >= trip_s - 0.001]
    assert disarmed_s - trip_s < 0.001 and not armed(r)   # the enables dropped at the same control step


def test_estop_latches_until_reset_estop(tmp_path):
    with emulated_rig(tmp_path) as r:
        assert drive_until(r, (0.5, 0.5), lambda: armed(r), timeout_s=5)
        r.board.child.send_signal(signal.SIGUSR2)   # press the button
        assert drive_until(r, (0.5, 0.5), lambda: r.probe.estop and r.probe.estop[-1].data is True, timeout_s=5)
        assert not armed(r)
        refused = call_reset(r)
        assert not refused.success and 'ESTOP_BUTTON_PRESSED' in refused.message
        r.board.child.send_signal(signal.SIGUSR2)   # release it
        drive(r, (0.5, 0.5), 0.3)                   # still latched after the release, whatever is commanded
        assert r.probe.estop[-1].data is True and not armed(r)
        accepted = call_reset(r)
        assert accepted.success, accepted.message
        assert drive_until(r, (0.0, 0.0), lambda: r.probe.estop[-1].data is False, timeout_s=5)
        assert not armed(r)                          # a reset does not arm
        assert drive_until(r, (0.5, 0.5), lambda: armed(r), timeout_s=5)
