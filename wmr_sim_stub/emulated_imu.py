"""An HWT901B emulated on a pseudo-terminal (docs/imu.md): the device side of the WIT protocol, for the
imu_driver's tests and for mock-hardware graphs. No rclpy.

It writes output cycles of the configured content at the configured rate from the physical values
set on it, and obeys the configuration commands. A baud mismatch is emulated through the pty's termios
speed: pyserial sets the speed on the slave, and tcgetattr on the master returns the slave's settings,
so the emulator knows the host's baud; while it differs from its own, the emulator writes random bytes
instead of frames and ignores what the host sends, as a UART at the wrong rate would.

A cycle holds the values of the moment it starts and reaches the host after its transmission time at
the baud (10 bits a byte), as the device's UART delivers it: imu_driver stamps samples with that moment
(docs/imu.md "Stamps"). Written at once, the emulated cycle arrived earlier than a real one. Values set
with the moment they are of (`measured_s`: mock_board's BoardImu gives the plant's state of each step
with the step's moment, docs/estimation.md §6.1) are transmitted from that moment, so that what the host
receives is the state of the moment the device sent it from; the thread sleeps until the next thing is
due, so a cycle leaves when its last byte would.
"""
from __future__ import annotations

import math
import os
import random
import termios
import threading
import time
import tty
from pathlib import Path

from wmr_hw_bridge.imu_mounting import quaternion_from_euler
from wmr_hw_bridge.wit_commands import BAUD_CODES, BITS_PER_BYTE, OUTPUT_RATE_CODES, UNLOCK_KEY, UNLOCK_VALID_S, Register
from wmr_hw_bridge.wit_protocol import (
    STANDARD_GRAVITY_M_S2,
    Acceleration,
    Angle,
    AngularVelocity,
    MagneticField,
    OutputContent,
    Quaternion,
    encode_reading,
)

HOST_SPEEDS = {getattr(termios, f'B{baud}'): baud for baud in BAUD_CODES}
FACTORY_CONTENT = (OutputContent.ACCELERATION | OutputContent.ANGULAR_VELOCITY | OutputContent.ANGLE
                   | OutputContent.MAGNETIC_FIELD)
COMMAND_POLL_S = 0.002   # the longest the thread sleeps: how soon a host command is seen


class EmulatedImu:
    """An HWT901B on a pseudo-terminal behind a by-id style link, run by a thread.

    Every 1/rate_hz it writes one output cycle: the frames of `content`, in type order, from the
    physical values set on it (sensor axes). It talks at `baud` (see the module doc for a mismatch).
    It obeys ``FF AA reg lo hi``: KEY = 0xB588 unlocks for 10 s; while unlocked, RSW, RRATE and BAUD
    writes take effect at once and SAVE copies the settings to `flash`; a replug (a power cycle)
    restores the settings from `flash`. A cycle sends the values last set; with `measured_s` None as of
    the cycle's start, else from measured_s (time.monotonic), the moment they are of (set the two together,
    under `lock`).
    """

    def __init__(self, link: Path, *, baud: int = 115200, rate_hz: float = 50.0,
                 content: OutputContent = FACTORY_CONTENT, values: tuple | None = None,
                 measured_s: float | None = None) -> None:
        self.link = link
        self.flash = (content, rate_hz, baud)
        self.content, self.rate_hz, self.baud = self.flash
        # the physical values (acceleration, angular velocity, angles) of the first cycle, measured at once
        self.acceleration_m_s2, self.angular_velocity_rad_s, self.angles_rad = values or (
            (0.5, -0.25, STANDARD_GRAVITY_M_S2), (0.01, -0.02, 0.75), (0.02, -0.03, 1.0))
        self.temperature_c = 31.5
        self.measured_s = measured_s
        self.version = 0x4A2C
        self.commands: list[tuple[int, int]] = []   # understood, in arrival order
        self.ignored_writes = 0                     # register writes while locked
        self.lock = threading.Lock()
        self._unlocked_until = -math.inf
        self._received = bytearray()
        self._rng = random.Random(3)
        self._sending: tuple[float, bytes] | None = None   # (when its last byte is on the line, the cycle)
        self._master = self._slave = None
        self._stop = threading.Event()
        self._plug()
        self._thread = threading.Thread(target=self._run, name='emulated_imu', daemon=True)
        self._thread.start()

    @property
    def host_baud(self) -> int | None:
        """The line rate the host has set on its end (None: unplugged, or a rate the device lacks)."""
        return HOST_SPEEDS.get(termios.tcgetattr(self._master)[4]) if self._master is not None else None

    def cycle(self) -> bytes:
        """One output cycle as the device sends it now."""
        q = quaternion_from_euler(*self.angles_rad)
        readings = {OutputContent.ACCELERATION: Acceleration(*self.acceleration_m_s2, self.temperature_c),
                    OutputContent.ANGULAR_VELOCITY: AngularVelocity(*self.angular_velocity_rad_s),
                    OutputContent.ANGLE: Angle(*self.angles_rad, self.version),
                    OutputContent.MAGNETIC_FIELD: MagneticField(210, -35, 410),
                    OutputContent.QUATERNION: Quaternion(q[3], q[0], q[1], q[2])}
        return b''.join(encode_reading(reading) for flag, reading in readings.items() if flag & self.content)

    def unplug(self) -> None:
        with self.lock:
            self._unplug()

    def replug(self) -> None:
        """A new pty behind the same link, and a power cycle: the saved settings come back."""
        with self.lock:
            self.content, self.rate_hz, self.baud = self.flash
            self._plug()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        with self.lock:
            self._unplug()

    def _plug(self) -> None:
        self._master, self._slave = os.openpty()
        tty.setraw(self._master)
        tty.setraw(self._slave)
        os.set_blocking(self._master, False)
        staging = self.link.with_name(self.link.name + '.new')
        os.symlink(os.ttyname(self._slave), staging)
        os.replace(staging, self.link)

    def _unplug(self) -> None:
        if self._master is None:
            return
        os.close(self._master)
        os.close(self._slave)
        self._sending = None
        self._master = self._slave = None
        self.link.unlink(missing_ok=True)

    def _run(self) -> None:
        next_cycle_s = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            due_s = now + COMMAND_POLL_S   # unplugged: only the replug to wait for
            with self.lock:
                if self._master is not None:
                    self._read_commands(now)
                    if self._sending is not None and now >= self._sending[0]:
                        self._write(self._sending[1])
                        self._sending = None
                    if now >= next_cycle_s and self._sending is None:
                        data = self.cycle()   # of measured_s (or now), on the host once transmitted from then
                        start_s = now if self.measured_s is None else self.measured_s
                        self._sending = (start_s + len(data) * BITS_PER_BYTE / self.baud, data)
                        next_cycle_s = max(next_cycle_s + 1.0 / self.rate_hz, now)
                    due_s = next_cycle_s if self._sending is None else self._sending[0]
            time.sleep(min(max(due_s - now, 0.0), COMMAND_POLL_S))

    def _write(self, data: bytes) -> None:
        if self.host_baud != self.baud:
            data = self._rng.randbytes(len(data))
        try:
            os.write(self._master, data)
        except BlockingIOError:
            pass   # nobody reads: the device's output is lost, as on a real line

    def _read_commands(self, now: float) -> None:
        try:
            data = os.read(self._master, 4096)
        except (BlockingIOError, OSError):
            return
        if self.host_baud != self.baud:
            return   # garbled on the wire
        self._received += data
        while True:
            start = self._received.find(b'\xff\xaa')
            if start < 0:
                del self._received[:-1]   # a last 0xFF may begin the next command
                return
            if len(self._received) - start < 5:
                del self._received[:start]
                return
            register, low, high = self._received[start + 2:start + 5]
            del self._received[:start + 5]
            self._apply(register, low | high << 8, now)

    def _apply(self, register: int, value: int, now: float) -> None:
        if register == Register.KEY and value == UNLOCK_KEY:
            self._unlocked_until = now + UNLOCK_VALID_S
        elif now > self._unlocked_until:
            self.ignored_writes += 1
            return
        elif register == Register.RSW:
            self.content = OutputContent(value)
        elif register == Register.RRATE:
            self.rate_hz = {code: rate for rate, code in OUTPUT_RATE_CODES.items()}[value]
        elif register == Register.BAUD:
            self.baud = {code: baud for baud, code in BAUD_CODES.items()}[value]
        elif register == Register.SAVE and value == 0:
            self.flash = (self.content, self.rate_hz, self.baud)
        self.commands.append((register, value))
