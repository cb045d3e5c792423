"""`mock_board`: the STM32F407 motor board emulated on a pseudo-terminal, for tests and demos.

`MockBoard` puts the firmware model (wmr_sim_stub.board_firmware.BoardFirmware) on a pseudo-terminal
(os.openpty, both ends raw) reachable through a stable symbolic link like /dev/serial/by-id, runs it
in real time (board time = wall time since boot, in a thread or the process's main loop), throttles
both directions to what the baud rate carries (10 bits per byte; a pty alone carries about 4 MB/s)
and injects link faults: dropped or corrupted bytes, a stall, an unplug (pty closed, link removed)
and a replug (new pty, relinked). No rclpy.

When the loop runs late it catches up in control periods: the board's record (events, watchdog
trips, telemetry stamps) is in board time as firmware would have it, only the bytes leave late.

With `--imu-link PATH` an HWT901B is emulated on a second pty (`BoardImu`), driven by the same
simulated robot through the robot sensor model, for imu_driver + state_estimator. With
`--ground-truth` the process also publishes the simulated robot's true state on `ground_truth/odom`
(wmr_sim_stub.ground_truth, the one part that uses rclpy, imported only then) for scoring.

Usage: `mock_board --link PATH [--scenario S] [--telemetry-hz N] ...` prints the device path (PATH, or
the pty's own path without --link) on its first line, then one line per board event (and per wheel
command with --log-commands). SIGUSR1 unplugs the board for --unplug-s seconds, SIGUSR2 toggles the
e-stop button, SIGINT/SIGTERM end it (with a last line of counters).
"""
from __future__ import annotations

import argparse
import math
import os
import select
import signal
import sys
import threading
import time
import tty
from collections import deque
from pathlib import Path
from typing import Callable, Sequence

from wmr_common.stop_signals import stop_request
from wmr_hw_bridge.link import DEFAULT_BAUD
from wmr_hw_bridge.messages import (
    Capability,
    FaultFlag,
    Message,
    WheelDutyCommand,
    WheelTorqueCommand,
)
from wmr_sim_stub.board_firmware import (
    BITS_PER_BYTE,
    BOTH_MODES,
    CATCH_UP_SLICE_S,
    DEFAULT_BUS_VOLTAGE_V,
    DEFAULT_CONTROL_PERIOD_S,
    DEFAULT_TELEMETRY_HZ,
    MAX_BURST_S,
    BoardEvent,
    BoardFirmware,
)
from wmr_hw_bridge.wit_protocol import OutputContent
from wmr_sim_stub.emulated_imu import EmulatedImu
from wmr_sim_stub.plant import SCENARIOS
from wmr_sim_stub.sensors import IMU_FAULTS, RobotSensorConfig, RobotSensors


class MockBoard:
    """BoardFirmware on a pseudo-terminal in real time, with fault injection; see the module doc.

    `start()` runs it in a thread (`stop()` ends it, or use it as a context manager); `service()` is
    one pass of the loop for callers that drive it themselves. Every method is thread-safe; hold
    `lock` to read several firmware fields consistently.
    """

    def __init__(self, link: str | os.PathLike | None = None, *, baud: int = DEFAULT_BAUD,
                 clock: Callable[[], float] = time.monotonic, firmware: BoardFirmware | None = None,
                 **firmware_options) -> None:
        if isinstance(baud, bool) or not isinstance(baud, int) or baud <= 0:
            raise ValueError(f'baud must be a positive integer, got {baud!r}')
        self.firmware = firmware if firmware is not None else BoardFirmware(**firmware_options)
        self.link = Path(link) if link is not None else None
        self.baud = baud
        self.lock = threading.RLock()
        self._clock = clock
        self._boot_s = clock()
        self._last_service_s = self._boot_s
        self._bytes_per_s = baud / BITS_PER_BYTE
        self._master: int | None = None
        self._slave: int | None = None
        self.pty_name = ''
        self._tx_budget = self._rx_budget = 0.0
        self._unsent = b''
        self._drop = {True: 0, False: 0}      # keyed by to_host
        self._corrupt = {True: 0, False: 0}
        self._stall_until_s = -math.inf
        self._replug_at_s: float | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._open_pty()

    @property
    def path(self) -> str:
        """What the host opens: the link, or the pty itself without one."""
        return str(self.link) if self.link is not None else self.pty_name

    @property
    def plugged(self) -> bool:
        return self._master is not None

    def board_time(self, now_s: float | None = None) -> float:
        """Board time (seconds since boot) of a clock() reading, by default now."""
        return (self._clock() if now_s is None else now_s) - self._boot_s

    def clock_time(self, board_s: float) -> float:
        """The clock() reading of a board time."""
        return board_s + self._boot_s

    # --- the pseudo-terminal ------------------------------------------------------------------

    def _open_pty(self) -> None:
        master, slave = os.openpty()
        tty.setraw(master)
        tty.setraw(slave)
        os.set_blocking(master, False)
        self._master, self._slave = master, slave   # the board keeps the slave open: no EIO while unplugged
        self.pty_name = os.ttyname(slave)
        if self.link is not None:
            staging = self.link.with_name(self.link.name + '.new')
            staging.unlink(missing_ok=True)
            os.symlink(self.pty_name, staging)
            os.replace(staging, self.link)          # atomic: the link never points nowhere half-made

    def _close_pty(self) -> None:
        for fd in (self._master, self._slave):
            if fd is not None:
                os.close(fd)
        self._master = self._slave = None
        if self.link is not None and self.link.is_symlink():
            self.link.unlink()

    def disappear(self) -> None:
        """Unplug: the pty closes (the host's reads fail) and the link is removed."""
        with self.lock:
            if self._master is None:
                return
            self._close_pty()
            self._unsent = b''
            self.firmware.discard_output()
            self.firmware.record_event('unplugged')

    def reappear(self) -> None:
        """Replug: a new pty behind the same link; the firmware has kept running (no reboot)."""
        with self.lock:
            if self._master is not None:
                return
            self._replug_at_s = None
            self._open_pty()
            self._tx_budget = self._rx_budget = 0.0
            self.firmware.record_event('replugged', self.pty_name)

    def unplug_for(self, duration_s: float) -> None:
        """Unplug now and replug after duration_s (done by the loop)."""
        with self.lock:
            self.disappear()
            self._replug_at_s = self._clock() + duration_s

    # --- link faults --------------------------------------------------------------------------

    def drop(self, count: int, to_host: bool = True) -> None:
        """Lose the next `count` bytes of one direction (board -> host by default)."""
        with self.lock:
            self._drop[to_host] += count

    def corrupt(self, count: int, to_host: bool = True) -> None:
        """Flip bits (XOR 0x55) in the next `count` bytes of one direction."""
        with self.lock:
            self._corrupt[to_host] += count

    def stall(self, duration_s: float) -> None:
        """Neither read nor write for duration_s (a USB stall); the firmware keeps running, so its
        watchdog sees the silence and its transmit buffer overflows."""
        with self.lock:
            self._stall_until_s = self._clock() + duration_s

    def _apply_faults(self, data: bytes, to_host: bool) -> bytes:
        dropped = min(self._drop[to_host], len(data))
        if dropped:
            self._drop[to_host] -= dropped
            data = data[dropped:]
        flipped = min(self._corrupt[to_host], len(data))
        if flipped:
            self._corrupt[to_host] -= flipped
            data = bytes(b ^ 0x55 for b in data[:flipped]) + data[flipped:]
        return data

    # --- the loop -----------------------------------------------------------------------------

    def service(self, now_s: float | None = None) -> None:
        """One pass of the loop: run the firmware up to now and move the bytes the line could carry
        since the last pass. A late pass replays the interval in slices of CATCH_UP_SLICE_S, so the
        frames the firmware produced meanwhile leave as they would have, instead of overflowing its
        transmit buffer in one burst; host bytes are read at the end (their true arrival is unknown)."""
        with self.lock:
            now_s = self._clock() if now_s is None else now_s
            t_s = self._last_service_s
            while True:
                t_s = min(now_s, t_s + CATCH_UP_SLICE_S)
                self._pass(t_s, read=t_s >= now_s)
                if t_s >= now_s:
                    return

    def _pass(self, now_s: float, read: bool) -> None:
        board_s = now_s - self._boot_s
        firmware = self.firmware
        firmware.advance(board_s)
        if self._replug_at_s is not None and now_s >= self._replug_at_s:
            self.reappear()
        elapsed = max(0.0, now_s - self._last_service_s)
        self._last_service_s = max(self._last_service_s, now_s)
        if self._master is None:
            firmware.discard_output()
            return
        burst = self._bytes_per_s * MAX_BURST_S
        self._tx_budget = min(self._tx_budget + elapsed * self._bytes_per_s, burst)
        self._rx_budget = min(self._rx_budget + elapsed * self._bytes_per_s, burst)
        if now_s < self._stall_until_s:
            return
        if read:
            self._read(board_s)
        self._write()

    def _read(self, board_s: float) -> None:
        allowed = int(self._rx_budget)
        if allowed <= 0:
            return
        try:
            data = os.read(self._master, allowed)
        except (BlockingIOError, InterruptedError):
            return
        self._rx_budget -= len(data)
        self.firmware.receive(self._apply_faults(data, to_host=False), board_s)

    def _write(self) -> None:
        if not self._unsent:
            allowed = int(self._tx_budget)
            chunk = self.firmware.take_output(allowed) if allowed > 0 else b''
            if not chunk:
                return
            self._tx_budget -= len(chunk)
            self._unsent = self._apply_faults(chunk, to_host=True)
        try:
            written = os.write(self._master, self._unsent)
        except (BlockingIOError, InterruptedError):
            return   # the pty is full: nobody is reading; the firmware's buffer takes the overflow
        self._unsent = self._unsent[written:]

    def wait(self) -> None:
        """Sleep until host bytes arrive or the next control period is due."""
        period = self.firmware.sim.control_period_s
        master = self._master
        if master is None:
            time.sleep(period)
            return
        try:
            select.select([master], [], [], period)
        except (OSError, ValueError):
            pass   # unplugged meanwhile by another thread

    def start(self) -> MockBoard:
        """Run the loop in a daemon thread."""
        if self._thread is not None:
            raise RuntimeError('the mock board is already running')
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name='mock_board', daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        while not self._stop.is_set():
            self.service()
            self.wait()

    def stop(self) -> None:
        """End the loop (if running) and remove the pty and the link."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
            self._thread = None
        with self.lock:
            self._close_pty()

    def __enter__(self) -> MockBoard:
        return self.start()

    def __exit__(self, *exc_info) -> None:
        self.stop()

    # --- the board's hardware, thread-safe ----------------------------------------------------

    def press_estop_button(self) -> None:
        with self.lock:
            self.firmware.press_estop_button()

    def release_estop_button(self) -> None:
        with self.lock:
            self.firmware.release_estop_button()

    def set_fault_condition(self, faults: FaultFlag) -> None:
        with self.lock:
            self.firmware.set_fault_condition(faults)

    def spin_wheels(self, left_revolutions: float, right_revolutions: float, duration_s: float) -> None:
        with self.lock:
            self.firmware.advance(self.board_time())
            self.firmware.spin_wheels(left_revolutions, right_revolutions, duration_s)


class BoardImu:
    """An HWT901B on its own pseudo-terminal, sensing the board's simulated robot with the robot sensor
    model's errors (wmr_sim_stub.sensors: bias, noise, mounting tilt, quantisation, drifting yaw), so
    that hw_bridge + imu_driver + state_estimator run against one plant (docs/estimation.md).

    A cycle is the state of the plant's latest step, transmitted from that step's moment, as the device
    samples and sends at once (docs/estimation.md §6.1): `update()` (after each board service) gives the
    device the reading of each new step with the step's moment on the board's clock (the device's). The
    cycles fall on the plant's steps (1 ms apart, a tenth of the output period); taking the step instead of
    propagating the state past it keeps the values the plant's own, and the board loop stays the only
    thread that runs the board (the device's thread taking the board's lock lost cycles to the contention).
    """

    CONTENT = OutputContent.ACCELERATION | OutputContent.ANGULAR_VELOCITY | OutputContent.ANGLE

    def __init__(self, link: str | os.PathLike, board: MockBoard, rate_hz: float = 100.0, seed: int = 0,
                 sensors: RobotSensorConfig | None = None, fault: str = '') -> None:
        self.board = board
        sim = board.firmware.sim
        pose = sim.ground_truth()
        self.model = RobotSensors(board.firmware.robot, sensors or RobotSensorConfig(fix_rate_hz=0.0), seed,
                                  (pose.x, pose.y, pose.yaw), fault)
        self._last_t: float | None = None
        # its first cycle, measured as the device starts, is of the plant, not of the emulator's defaults
        values, measured_s = self._reading()
        self.device = EmulatedImu(Path(link), rate_hz=rate_hz, content=self.CONTENT, values=values,
                                  measured_s=measured_s)

    def _reading(self) -> tuple[tuple, float] | None:
        """The device's physical values of the plant's latest step and the step's moment on the board's clock
        (None: the plant has not stepped since the last reading)."""
        with self.board.lock:
            sim = self.board.firmware.sim
            if sim.t == self._last_t:
                return None
            reading = self.model.imu(sim, sim.t - self._last_t if self._last_t is not None else sim.control_period_s)
            self._last_t = sim.t
            measured_s = self.board.clock_time(sim.t)
        return (reading.accel, reading.gyro, (reading.roll_rad, reading.pitch_rad, reading.yaw_rad)), measured_s

    def update(self) -> None:
        """Give the device the reading of the plant's latest step with its moment (call after each board
        service)."""
        reading = self._reading()
        if reading is None:
            return
        (accel, gyro, angles), measured_s = reading
        with self.device.lock:
            device = self.device
            device.acceleration_m_s2, device.angular_velocity_rad_s, device.angles_rad = accel, gyro, angles
            device.measured_s = measured_s

    def stop(self) -> None:
        self.device.stop()


def publish_ground_truth(board: MockBoard, publisher) -> None:
    """Offer the plant's true state, read with the board's clock under the lock, to the publisher."""
    with board.lock:
        sim = board.firmware.sim
        truth, t_sim_s, board_now_s = sim.ground_truth(), sim.t, board.board_time()
    publisher.offer(truth, t_sim_s, board_now_s)


def _parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog='mock_board', description=(
        'Emulate the wmr STM32 motor board on a pseudo-terminal. Prints the device path on the first '
        'line, then the board events. SIGUSR1: unplug for --unplug-s; SIGUSR2: toggle the e-stop button.'))
    parser.add_argument('--link', help='make this path a symbolic link to the pty (like /dev/serial/by-id/...)')
    parser.add_argument('--scenario', default='nominal', choices=sorted(SCENARIOS), help='simulated plant')
    parser.add_argument('--seed', type=int, default=0, help='seed of the scenario\'s torque disturbance')
    parser.add_argument('--telemetry-hz', type=int, default=DEFAULT_TELEMETRY_HZ,
                        help='TELEMETRY rate at power-up (the host\'s CONFIGURE changes it)')
    parser.add_argument('--initial-pose', type=float, nargs=3, metavar=('X_M', 'Y_M', 'YAW_RAD'),
                        help='start pose of the simulated robot')
    parser.add_argument('--baud', type=int, default=DEFAULT_BAUD, help='line rate the pty is throttled to')
    parser.add_argument('--control-period-s', type=float, default=DEFAULT_CONTROL_PERIOD_S,
                        help='firmware control loop period (targets held this long)')
    parser.add_argument('--bus-voltage', type=float, default=DEFAULT_BUS_VOLTAGE_V, help='motor supply [V]')
    parser.add_argument('--count-offset', type=int, default=0, help='encoder counts at boot (e.g. near the int32 wrap)')
    parser.add_argument('--no-current-control', action='store_true',
                        help='a board without current loops: DUTY mode only')
    parser.add_argument('--unplug-s', type=float, default=1.0, help='how long SIGUSR1 unplugs the board [s]')
    parser.add_argument('--imu-link', help='also emulate the HWT901B on a second pty linked here, sensing the same '
                        'simulated robot with the robot sensor model (docs/estimation.md)')
    parser.add_argument('--imu-fault', choices=IMU_FAULTS, default='',
                        help='a broken emulated IMU (docs/estimation.md §3.12, §3.16): frozen at its first reading, its y and z '
                        'axes flipped, or only its accelerometer stuck, reading zeros or clipped at ±0.5 m/s² on x, y')
    parser.add_argument('--imu-rate-hz', type=float, default=100.0, help='output rate of the emulated IMU')
    parser.add_argument('--ground-truth', action='store_true',
                        help='publish the simulated robot\'s true state on ground_truth/odom (ROS) for scoring')
    parser.add_argument('--ground-truth-hz', type=float, default=None,
                        help='rate of ground_truth/odom in simulated time (default 200)')
    parser.add_argument('--namespace', default='', help='ROS namespace of ground_truth/odom (e.g. robot1)')
    parser.add_argument('--log-commands', action='store_true',
                        help='print every wheel command received, with the CLOCK_MONOTONIC time it was decoded')
    return parser.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point `mock_board`."""
    args = _parse_args(argv)
    options = dict(scenario=args.scenario, seed=args.seed, telemetry_hz=args.telemetry_hz,
                   initial_pose=tuple(args.initial_pose) if args.initial_pose else None,
                   control_period_s=args.control_period_s, bus_voltage_v=args.bus_voltage,
                   count_offset=args.count_offset,
                   capabilities=Capability.DUTY_MODE if args.no_current_control else BOTH_MODES)
    truth = None
    if args.ground_truth:   # before the board: its link appears once the whole process is ready
        from wmr_sim_stub.ground_truth import DEFAULT_RATE_HZ, GroundTruthPublisher  # noqa: PLC0415 (rclpy only when asked)
        try:
            truth = GroundTruthPublisher(args.namespace, DEFAULT_RATE_HZ if args.ground_truth_hz is None else args.ground_truth_hz)
        except Exception as error:   # a refused rate or namespace, or rclpy's own refusal
            say(f'error: ground truth: {error}')
            return 2
    try:
        try:
            board = MockBoard(args.link, baud=args.baud, **options)
        except (ValueError, OSError) as error:
            say(f'error: {error}')
            return 2
        return serve(board, unplug_s=args.unplug_s, log_commands=args.log_commands, imu_link=args.imu_link,
                     imu_rate_hz=args.imu_rate_hz, imu_seed=args.seed, imu_fault=args.imu_fault, ground_truth=truth)
    finally:
        if truth is not None:
            truth.close()


def say(line: str) -> None:
    """Print a line of the board's log. A closed stdout (`mock_board ... | head -1`) loses the rest of
    the log, not the board: the BrokenPipeError ended the process with a traceback (the host's link
    gone with it); from then on the log goes to /dev/null."""
    try:
        print(line, flush=True)
    except BrokenPipeError:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)


def serve(board: MockBoard, *, unplug_s: float, log_commands: bool, imu_link: str | None = None,
          imu_rate_hz: float = 100.0, imu_seed: int = 0, imu_fault: str = '', ground_truth=None) -> int:
    """The board process's loop (mock_board, and firmware/run_emulated with the firmware image):
    print the device path, then the board events; SIGUSR1 unplugs for unplug_s, SIGUSR2 toggles the
    e-stop button, SIGINT/SIGTERM end it with a last line of counters. With imu_link, an HWT901B
    sensing the same plant (BoardImu, broken as imu_fault says) is served beside it; ground_truth (a GroundTruthPublisher) is
    offered the plant's state after every pass."""
    def print_event(event: BoardEvent) -> None:
        say(f'{event.t_s:.6f} {event.kind} {event.detail}'.rstrip())

    say(board.path)   # first line: what the host opens
    say(f'pty {board.pty_name}')
    imu = None
    if imu_link:
        try:
            imu = BoardImu(imu_link, board, rate_hz=imu_rate_hz, seed=imu_seed, fault=imu_fault)
        except (ValueError, OSError) as error:
            say(f'error: IMU: {error}')
            board.stop()
            return 2
        say(f'imu {imu_link}')
    for event in board.firmware.events:   # the boot, logged before the path could be printed
        print_event(event)
    board.firmware.on_event = print_event
    if log_commands:
        def print_command(message: Message, board_s: float) -> None:
            if isinstance(message, (WheelTorqueCommand, WheelDutyCommand)):
                say(f'{board_s:.6f} command {message!r} monotonic {time.monotonic():.6f}')
        board.firmware.on_message = print_command
    requests: deque[Callable[[], None]] = deque()

    def toggle_button() -> None:
        (board.release_estop_button if board.firmware.estop_button else board.press_estop_button)()

    stop = stop_request()   # with a stop requested since the process started
    signal.signal(signal.SIGUSR1, lambda *_: requests.append(lambda: board.unplug_for(unplug_s)))
    signal.signal(signal.SIGUSR2, lambda *_: requests.append(toggle_button))
    try:
        while not stop:
            while requests:
                requests.popleft()()
            board.service()
            if imu is not None:
                imu.update()
            if ground_truth is not None:
                publish_ground_truth(board, ground_truth)
            board.wait()
    finally:
        if imu is not None:
            imu.stop()
        board.stop()
        firmware = board.firmware
        say(f'{firmware.now_s:.6f} exit tx_frames {firmware.tx_frames} tx_overflows {firmware.tx_overflows} '
              f'rx_frames {firmware.decoder.counters.frames} watchdog_trips {len(firmware.watchdog_trips)}'
              + (f' ground_truth {ground_truth.published}' if ground_truth is not None else ''))
        stop.ignore_from_now_on()
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
