"""HWT901B configuration commands (docs/imu.md): 5 bytes ``FF AA reg lo hi``, no checksum.

``unlock`` (KEY 0x69 = 0xB588, valid 10 s), ``set_output_content`` (RSW 0x02), ``set_output_rate``
(RRATE 0x03), ``set_baud`` (BAUD 0x04), ``save`` (SAVE 0x00); ``DeviceConfiguration`` plans the
sequence that brings a device to the wanted configuration. Pure.
"""
from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from .wit_protocol import ALL_CONTENT, FRAME_LEN, OutputContent, content_names

# --- configuration commands -----------------------------------------------------------------------

class Register(enum.IntEnum):
    SAVE = 0x00
    RSW = 0x02       # output content
    RRATE = 0x03     # output rate
    BAUD = 0x04
    KEY = 0x69


UNLOCK_KEY = 0xB588
UNLOCK_VALID_S = 10.0   # the device locks its registers again this long after an unlock
OUTPUT_RATE_CODES = {0.2: 0x01, 0.5: 0x02, 1.0: 0x03, 2.0: 0x04, 5.0: 0x05, 10.0: 0x06, 20.0: 0x07,
                     50.0: 0x08, 100.0: 0x09, 125.0: 0x0A, 200.0: 0x0B}
BAUD_CODES = {4800: 1, 9600: 2, 19200: 3, 38400: 4, 57600: 5, 115200: 6, 230400: 7, 460800: 8, 921600: 9}
BITS_PER_BYTE = 10      # 8N1 on the UART


def write_register(register: int, value: int) -> bytes:
    """``FF AA reg lo hi``."""
    if not 0 <= register <= 0xFF or not 0 <= value <= 0xFFFF:
        raise ValueError(f'register 0x{register:X} = {value}: need register 0 ... 0xFF and value 0 ... 0xFFFF')
    return bytes([0xFF, 0xAA, register, value & 0xFF, value >> 8])


def unlock() -> bytes:
    return write_register(Register.KEY, UNLOCK_KEY)


def save() -> bytes:
    return write_register(Register.SAVE, 0)


def set_output_rate(rate_hz: float) -> bytes:
    return write_register(Register.RRATE, output_rate_code(rate_hz))


def set_output_content(content: OutputContent) -> bytes:
    if not content or int(content) & ~int(ALL_CONTENT):
        raise ValueError(f'output content must be a non-empty set of OutputContent bits, got 0x{int(content):X}')
    return write_register(Register.RSW, int(content))


def set_baud(baud: int) -> bytes:
    return write_register(Register.BAUD, baud_code(baud))


def output_rate_code(rate_hz: float) -> int:
    for rate, code in OUTPUT_RATE_CODES.items():
        if math.isclose(rate_hz, rate, rel_tol=1e-9):
            return code
    raise ValueError(f'output rate {rate_hz!r} Hz is not one the device has: {sorted(OUTPUT_RATE_CODES)}')


def baud_code(baud: int) -> int:
    if isinstance(baud, bool) or baud not in BAUD_CODES:
        raise ValueError(f'baud {baud!r} is not one the device has: {sorted(BAUD_CODES)}')
    return BAUD_CODES[baud]


@dataclass(frozen=True)
class DeviceConfiguration:
    """What the driver writes to the device: output content and rate, and the line rate.

    Refused (ValueError) when the output does not fit the line: each cycle carries one 11-byte frame
    per content bit, 10 bits per byte.
    """

    output_rate_hz: float
    content: OutputContent
    baud: int

    def __post_init__(self) -> None:
        output_rate_code(self.output_rate_hz)
        set_output_content(self.content)
        baud_code(self.baud)
        needed = self.bits_per_second
        if needed > self.baud:
            raise ValueError(f'{len(content_names(self.content))} frames at {self.output_rate_hz} Hz need '
                             f'{needed:.0f} bit/s, more than {self.baud} baud carries')

    @property
    def bits_per_second(self) -> float:
        return self.output_rate_hz * len(content_names(self.content)) * FRAME_LEN * BITS_PER_BYTE

    def steps(self, device_baud: int) -> list[bytes | int]:
        """The sequence for a device answering at device_baud: commands (bytes) to write in order, and
        where the host must follow a baud change, the new baud (int).

        unlock, content, rate, then save; with a baud change the BAUD write comes before the save, the
        host follows, and unlock + save go out at the new baud so that everything is saved there.
        """
        head = [unlock(), set_output_content(self.content), set_output_rate(self.output_rate_hz)]
        if device_baud == self.baud:
            return head + [save()]
        return head + [set_baud(self.baud), self.baud, unlock(), save()]
