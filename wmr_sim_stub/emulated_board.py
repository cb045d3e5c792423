"""The motor-board firmware image (firmware/build/wmr_board.elf) on an emulated STM32F407.

`EmulatedBoardFirmware` runs the very ELF built for the robot on a Cortex-M4 emulated by unicorn
(ARM Thumb, M-class, with its FPU) and models, in Python, the few peripherals the firmware touches
(docs/firmware.md "Emulation"): RCC and flash (ready bits), GPIO (the e-stop input, the bridges'
enables), TIM7 (the microsecond clock), TIM2/TIM5 in encoder mode (counts from the simulator plant's
wheel angles, the right encoder mounted mirrored), TIM1's PWM compare registers (the duties that
drive the plant through the motor model), USART1 with DMA2 (reception into the firmware's circular
ring, transmission from its buffer at the line rate), ADC1 (the bus voltage through the board's
divider), the IWDG (resets the CPU when the firmware stops refreshing it) and the 96-bit unique ID.

Emulated time: every read of the microsecond clock advances board time by `loop_quantum_us` (one pass
of the firmware's polled superloop reads it once), so board time is a pure function of the firmware's
execution and the input's arrival; `advance(t)` runs the CPU until its clock reaches t. The plant
(wmr_sim_stub.plant.Simulator, the same physics as mock_board) steps once per millisecond of board
time with the wheel torques the PWM and the motor model give.

It has the interface of `BoardFirmware` that `MockBoard` drives (receive, advance, take_output,
events, watchdog_trips, the e-stop button), so `MockBoard(link, firmware=EmulatedBoardFirmware(...))`
is the firmware on a pseudo-terminal, and `run_emulated` (the `firmware/run_emulated` script) is a
drop-in for `mock_board`. What the firmware does is seen as a host would see it: the board events are
read from the frames it sends (STATUS, ACK, HELLO) and the pins it drives.
"""
from __future__ import annotations

import argparse
import math
import os
import struct
import zlib
from collections import deque
from pathlib import Path
from typing import Callable, Sequence

from unicorn import UC_ARCH_ARM, UC_ERR_OK, UC_MODE_MCLASS, UC_MODE_THUMB, Uc, UcError
from unicorn.unicorn_py3 import unicorn as unicorn_binding
from unicorn.arm_const import UC_ARM_REG_PC, UC_ARM_REG_SP, UC_CPU_ARM_CORTEX_M4

from wmr_control.model import RobotParams, load_robot_params
from wmr_hw_bridge.framing import PROTOCOL_VERSION, FrameDecoder
from wmr_hw_bridge.link import DEFAULT_BAUD
from wmr_hw_bridge.messages import (
    Ack,
    ControlMode,
    Heartbeat,
    Hello,
    Message,
    Status,
    StatusFlag,
    Telemetry,
    WheelDutyCommand,
    WheelTorqueCommand,
    decode_message,
)
from wmr_hw_bridge.motor_model import MotorParams, load_motor_params, wheel_torque_nm
from wmr_sim_stub.board_firmware import (
    BITS_PER_BYTE,
    DEFAULT_BUS_VOLTAGE_V,
    MAX_BURST_S,
    BoardEvent,
    WatchdogTrip,
)
from wmr_sim_stub.mock_board import MockBoard, serve
from wmr_sim_stub.plant import SCENARIOS, Scenario, Simulator, scenario_by_name

REPO = Path(__file__).resolve().parent.parent
DEFAULT_ELF = REPO / 'firmware' / 'build' / 'wmr_board.elf'
PLANT_PERIOD_US = 1000            # the plant steps once per millisecond of board time (as mock_board)
DEFAULT_LOOP_QUANTUM_US = 200     # board time per pass of the firmware's superloop (per clock read)
SLICE_INSTRUCTIONS = 200_000      # the CPU runs in slices of at most this many instructions ...
CORE_HZ = 168_000_000             # ... which take this long when the firmware stops reading its clock
SKIP_PASS_US = 40_000             # when skipping, one pass per this (the 16-bit timer laps in 65.5 ms)
MAX_CATCH_UP_S = 0.1              # on a pty in real time: a late emulator replays at most this much (half the watchdog)
DEFAULT_UID = bytes.fromhex('574d52205354493230373031')   # 'WMR STM32 0701' style, 96 bits
VBUS_DIVIDER = 11.0               # the board's 47 kΩ / 4.7 kΩ divider (docs/firmware.md "Pin map")
ADC_FULL_SCALE_V = 3.3
LSI_HZ = 32000                    # the IWDG's clock, nominal

# memory map (RM0090 §2.3 Table 1)
FLASH_BASE, FLASH_SIZE = 0x08000000, 0x100000
SRAM_BASE, SRAM_SIZE = 0x20000000, 0x20000
SYSTEM_PAGE = 0x1FFF7000          # holds the unique ID at 0x1FFF7A10
UID_ADDRESS = 0x1FFF7A10
PERIPHERAL_BASE, PERIPHERAL_SIZE = 0x40000000, 0x80000
SCS_BASE, SCS_SIZE = 0xE000E000, 0x1000

# registers the model gives behaviour to (firmware/bsp/stm32f407.h, RM0090)
RCC_CR, RCC_CFGR = 0x40023800, 0x40023808
TIM1, TIM2, TIM5, TIM7 = 0x40010000, 0x40000000, 0x40000C00, 0x40001400
TIM_CCER, TIM_CNT, TIM_ARR, TIM_CCR1 = 0x20, 0x24, 0x2C, 0x34
GPIOC_IDR = 0x40020800 + 0x10
GPIOE_ODR, GPIOE_BSRR = 0x40021000 + 0x14, 0x40021000 + 0x18
PIN_ESTOP, PIN_EN_LEFT, PIN_EN_RIGHT = 13, 7, 8
USART1_SR = 0x40011000
ADC1_DR = 0x4001204C
IWDG_KR, IWDG_PR, IWDG_RLR, IWDG_SR = 0x40003000, 0x40003004, 0x40003008, 0x4000300C
DMA2 = 0x40026400
RX_STREAM, TX_STREAM = 2, 7
DMA_CR_EN = 1


def _stream_register(stream: int, offset: int) -> int:
    return DMA2 + 0x10 + 0x18 * stream + offset


DMA_RX_CR, DMA_RX_NDTR, DMA_RX_M0AR = (_stream_register(RX_STREAM, o) for o in (0x0, 0x4, 0xC))
DMA_TX_CR, DMA_TX_NDTR, DMA_TX_M0AR = (_stream_register(TX_STREAM, o) for o in (0x0, 0x4, 0xC))


def load_elf_segments(path: Path) -> tuple[list[tuple[int, bytes]], int]:
    """The loadable segments (physical address, bytes) of a 32-bit little-endian ARM ELF, and its entry."""
    data = path.read_bytes()
    if data[:4] != b'\x7fELF' or data[4] != 1 or data[5] != 1 or struct.unpack_from('<H', data, 18)[0] != 40:
        raise ValueError(f'{path} is not a 32-bit little-endian ARM ELF')
    entry, phoff = struct.unpack_from('<II', data, 24)
    phentsize, phnum = struct.unpack_from('<HH', data, 42)
    segments = []
    for i in range(phnum):
        p_type, offset, _vaddr, paddr, filesz, _memsz, _flags, _align = struct.unpack_from(
            '<8I', data, phoff + i * phentsize)
        if p_type == 1 and filesz:   # PT_LOAD, at its load (physical) address: .data's image is in flash
            segments.append((paddr, data[offset:offset + filesz]))
    return segments, entry


class EmulatedBoardFirmware:
    """The firmware ELF on an emulated STM32F407 with the simulator as its robot; see the module doc.

    The same interface as BoardFirmware: `receive(data, t)`, `advance(t)`, `take_output(n)`, board
    time t in seconds. Hardware: `press_estop_button()`, `release_estop_button()`, `bus_voltage_v`.
    Records: `events`, `watchdog_trips`, `telemetry_log` (set to a list), `statuses`, `resets`.
    """

    def __init__(self, elf: str | Path = DEFAULT_ELF, robot: RobotParams | None = None,
                 motor: MotorParams | None = None, *, scenario: str | Scenario = 'nominal', seed: int = 0,
                 initial_pose: tuple[float, float, float] | None = None,
                 bus_voltage_v: float = DEFAULT_BUS_VOLTAGE_V, count_offset: int = 0,
                 baud: int = DEFAULT_BAUD, uid: bytes = DEFAULT_UID,
                 loop_quantum_us: int = DEFAULT_LOOP_QUANTUM_US,
                 on_event: Callable[[BoardEvent], None] | None = None,
                 on_message: Callable[[Message, float], None] | None = None) -> None:
        self.elf = Path(elf)
        if not self.elf.is_file():
            raise ValueError(f'no firmware image at {self.elf}: build it with `make -C firmware`')
        self.robot = robot if robot is not None else load_robot_params()
        self.motor = motor if motor is not None else load_motor_params()
        scenario = scenario_by_name(scenario) if isinstance(scenario, str) else scenario
        self.sim = Simulator(self.robot, scenario, seed=seed, control_period_s=PLANT_PERIOD_US * 1e-6,
                             max_substep_s=0.001, initial_pose=initial_pose)
        if not (math.isfinite(bus_voltage_v) and bus_voltage_v >= 0):
            raise ValueError(f'bus_voltage_v must be finite and >= 0, got {bus_voltage_v!r}')
        if len(uid) != 12:
            raise ValueError('the unique ID is 96 bits (12 bytes)')
        if isinstance(loop_quantum_us, bool) or not isinstance(loop_quantum_us, int) or not 1 <= loop_quantum_us <= 500:
            raise ValueError(f'loop_quantum_us must be an integer in [1, 500], got {loop_quantum_us!r}')
        self.bus_voltage_v = float(bus_voltage_v)
        self.count_offset = int(count_offset)
        self.baud = baud
        self.uid = uid
        self.board_id = zlib.crc32(uid)      # what the firmware must report in HELLO
        self.loop_quantum_us = loop_quantum_us
        self.on_event = on_event
        self.on_message = on_message
        self._tick_rad = 2 * math.pi / self.robot.encoder_ticks_per_rev
        self._ticks: tuple[int, int] | None = None
        self.estop_button = False
        # records, as a host sees them
        self.events: list[BoardEvent] = []
        self.watchdog_trips: list[WatchdogTrip] = []
        self.telemetry_log: list[Telemetry] | None = None
        self.statuses: list[Status] = []
        self.acks: list[Ack] = []
        self.resets = 0                      # IWDG resets
        self.decoder = FrameDecoder()        # host -> board frames delivered (for the records only)
        self._board_frames = FrameDecoder()  # board -> host frames sent
        self.tx_frames = 0
        self._tx = bytearray()
        self._commands: deque[tuple[int, float]] = deque(maxlen=256)   # (seq, board time taken) not NACKed
        self._in_ring: list[int] = []        # seqs of commands delivered, not yet taken by the firmware
        self._clock_us = 0                   # the firmware's clock at its last read
        self.motor_torque_nm = (0.0, 0.0)    # left, right: what the drives made in the last plant step
        self.duty = (0.0, 0.0)               # left, right: forward-positive, from the PWM registers
        self.virtual_us = 0
        self._jump_us = 0                    # the next clock read's step when skipping (else the quantum)
        self._target_us = 0
        self._hook_error: BaseException | None = None
        self._segments, _ = load_elf_segments(self.elf)
        self._uc = self._make_cpu()
        self._power_on()

    # --- CPU and memory -----------------------------------------------------------------------

    def _make_cpu(self) -> Uc:
        uc = Uc(UC_ARCH_ARM, UC_MODE_THUMB | UC_MODE_MCLASS)
        uc.ctl_set_cpu_model(UC_CPU_ARM_CORTEX_M4)
        uc.mem_map(FLASH_BASE, FLASH_SIZE)
        uc.mem_map(SRAM_BASE, SRAM_SIZE)
        uc.mem_map(SYSTEM_PAGE, 0x1000)
        # the peripherals' accessors straight on unicorn's C API: the binding's mmio_map wraps each
        # access in two more Python frames, a third of the emulator's time (unicorn 2.1, pinned)
        self._accessors = (unicorn_binding.MMIO_READ_CFUNC(self._raw_read),
                           unicorn_binding.MMIO_WRITE_CFUNC(self._raw_write))
        status = unicorn_binding.uclib.uc_mmio_map(uc._uch, PERIPHERAL_BASE, PERIPHERAL_SIZE, self._accessors[0],
                                                   None, self._accessors[1], None)
        if status != UC_ERR_OK:
            raise UcError(status)
        uc.mmio_map(SCS_BASE, SCS_SIZE, lambda uc_, offset, size, data: self._scs.get(offset, 0), None,
                    self._scs_write, None)
        for address, data in self._segments:
            if not FLASH_BASE <= address < FLASH_BASE + FLASH_SIZE:
                raise ValueError(f'{self.elf}: a segment outside flash at 0x{address:08x}')
            uc.mem_write(address, data)
        uc.mem_write(UID_ADDRESS, self.uid)
        return uc

    def _scs_write(self, uc, offset, size, value, data) -> None:
        self._scs[offset] = value

    def _power_on(self) -> None:
        """Reset: peripherals to their reset values, the core from the vector table (PM0214 §2.3.4)."""
        self._registers: dict[int, int] = {}
        self._scs: dict[int, int] = {}
        self._encoder_base = {TIM2: 0, TIM5: 0}  # counter = base + sign · ticks
        self._rx_ring: tuple[int, int] | None = None   # (address, size) once the firmware armed the DMA
        self._rx_position = 0
        self._tx_busy_until_us = 0
        self._iwdg_running = False
        self._iwdg_refreshed_us = self.virtual_us
        self._update_iwdg_timeout()
        self._halted = False
        self._reset_pending = False
        self._clock_read_stopped = False
        stack, reset = struct.unpack('<II', bytes(self._uc.mem_read(FLASH_BASE, 8)))
        self._uc.reg_write(UC_ARM_REG_SP, stack)
        self._pc = reset | 1
        self._last_status: Status | None = None
        self._was_armed = False

    def poke(self, address: int, data: bytes) -> None:
        """Write the board's memory as a debug probe would (e.g. patch the image to make it hang)."""
        self._uc.mem_write(address, bytes(data))
        self._uc.ctl_remove_cache(address, address + len(data))

    def peek(self, address: int, size: int) -> bytes:
        return bytes(self._uc.mem_read(address, size))

    # --- time ---------------------------------------------------------------------------------

    @property
    def now_s(self) -> float:
        return self.virtual_us * 1e-6


    def advance(self, now_s: float) -> None:
        """Run the firmware (and the plant, the DMA, the IWDG) until board time now_s."""
        target_us = round(now_s * 1e6)
        while self.virtual_us < target_us:
            if self._halted:   # a hung or faulted core: only time passes, until the IWDG bites
                self._tick(min(target_us - self.virtual_us, PLANT_PERIOD_US))
            else:
                self._target_us = target_us
                started_us = self.virtual_us
                try:
                    self._uc.emu_start(self._pc, 0xFFFFFFFE, count=SLICE_INSTRUCTIONS)
                    if self._hook_error is not None:
                        error, self._hook_error = self._hook_error, None
                        raise error
                    self._pc = self._uc.reg_read(UC_ARM_REG_PC) | 1
                    if self.virtual_us == started_us:   # busy without reading the clock (a hang): time
                        self._tick(SLICE_INSTRUCTIONS * 1_000_000 // CORE_HZ)   # still passes, at ~1 IPC
                except UcError as error:
                    self._halted = True
                    self.record_event('cpu_fault', f'{error} at 0x{self._uc.reg_read(UC_ARM_REG_PC):08x}')
            if self._reset_pending:
                self._power_on()

    def skip(self, duration_s: float) -> None:
        """Let duration_s of board time pass with the firmware running one superloop pass per
        SKIP_PASS_US instead of one per loop quantum: what an emulator too slow for real time does
        instead of falling behind. To the firmware it is a loop that stalls between passes (it sees the
        gaps); its 16-bit microsecond timer never laps unseen and its control step still refreshes the
        IWDG. The plant runs every millisecond. The first pass takes the bytes delivered before."""
        end_us = self.virtual_us + round(duration_s * 1e6)
        self.advance(min(end_us, self.virtual_us + self.loop_quantum_us) * 1e-6)
        while self.virtual_us < end_us:
            self._jump_us = min(SKIP_PASS_US, end_us - self.virtual_us)
            self.advance((self.virtual_us + self._jump_us) * 1e-6)
        self._jump_us = 0

    def _tick(self, elapsed_us: int) -> None:
        """Board time moves on: plant steps at each millisecond crossed, IWDG check."""
        before = self.virtual_us
        self.virtual_us += elapsed_us
        while before // PLANT_PERIOD_US < self.virtual_us // PLANT_PERIOD_US:
            self._step_plant()
            before += PLANT_PERIOD_US
        if (self._iwdg_running and not self._reset_pending
                and self.virtual_us - self._iwdg_refreshed_us > self._iwdg_timeout_us):
            self.resets += 1
            self.record_event('iwdg_reset', f'not refreshed for {(self.virtual_us - self._iwdg_refreshed_us) / 1e3:.1f} ms')
            self._reset_pending = True   # done by advance(), outside the CPU's hooks

    def _update_iwdg_timeout(self) -> None:
        prescaler = 4 << (self._registers.get(IWDG_PR, 0) & 7)
        reload = self._registers.get(IWDG_RLR, 0xFFF) & 0xFFF
        self._iwdg_timeout_us = (reload + 1) * prescaler * 1_000_000 // LSI_HZ

    # --- the robot ----------------------------------------------------------------------------

    @property
    def armed(self) -> bool:
        """Both bridges enabled (the pins the firmware drives)."""
        odr = self._registers.get(GPIOE_ODR, 0)
        return bool(odr >> PIN_EN_LEFT & 1 and odr >> PIN_EN_RIGHT & 1)

    def _pwm_duty(self, forward_channel: int, backward_channel: int) -> float:
        period = (self._registers.get(TIM1 + TIM_ARR, 0xFFFF) & 0xFFFF) + 1
        ccr = lambda ch: self._registers.get(TIM1 + TIM_CCR1 + 4 * (ch - 1), 0) & 0xFFFF  # noqa: E731
        return (min(ccr(forward_channel), period) - min(ccr(backward_channel), period)) / period

    def _step_plant(self) -> None:
        wheels = self.sim.wheels()
        odr = self._registers.get(GPIOE_ODR, 0)
        # left motor: RPWM (CH1) forward; right motor mirrored: its LPWM (CH4) drives the robot forward
        duties = (self._pwm_duty(1, 2), self._pwm_duty(4, 3))
        enabled = (odr >> PIN_EN_LEFT & 1, odr >> PIN_EN_RIGHT & 1)
        self.duty = tuple(d if on else 0.0 for d, on in zip(duties, enabled))
        torques = []
        for duty, on, rate in zip(duties, enabled, (wheels.rate_left_rad_s, wheels.rate_right_rad_s)):
            # BTS7960 with its enables low: both half-bridges open, the motor coasts
            torques.append(wheel_torque_nm(self.motor, duty * self.bus_voltage_v, rate) if on else 0.0)
        self.motor_torque_nm = (torques[0], torques[1])
        self.sim.step(torques[0], torques[1])
        self._ticks = None

    def _wheel_ticks(self) -> tuple[int, int]:
        if self._ticks is None:   # once per plant step: both encoder reads of a control step use it
            wheels = self.sim.wheels()
            self._ticks = tuple(round(angle / self._tick_rad) + self.count_offset
                                for angle in (wheels.angle_left_rad, wheels.angle_right_rad))
        return self._ticks

    def _encoder_count(self, timer: int) -> int:
        left, right = self._wheel_ticks()
        # the right encoder is mounted mirrored (counts down when the robot drives forward); a timer
        # with TI1 inverted (CCER.CC1P) counts the other way
        ticks, mounted = (left, 1) if timer == TIM2 else (right, -1)
        inverted = -1 if self._registers.get(timer + TIM_CCER, 0) & 0b10 else 1
        return (self._encoder_base[timer] + mounted * inverted * ticks) & 0xFFFFFFFF

    def press_estop_button(self) -> None:
        self.estop_button = True

    def release_estop_button(self) -> None:
        self.estop_button = False

    # --- peripherals --------------------------------------------------------------------------

    def _raw_read(self, handle, offset: int, size: int, data) -> int:
        try:
            return self._mmio_read(self._uc, offset)
        except BaseException as error:   # an exception cannot cross the C frames: stop and re-raise
            self._hook_error = self._hook_error or error
            self._uc.emu_stop()
            return 0

    def _raw_write(self, handle, offset: int, size: int, value: int, data) -> None:
        try:
            self._mmio_write(self._uc, offset, value)
        except BaseException as error:
            self._hook_error = self._hook_error or error
            self._uc.emu_stop()

    def _mmio_read(self, uc, offset: int) -> int:
        address = PERIPHERAL_BASE + offset
        value = self._registers.get(address, 0)
        if address == TIM7 + TIM_CNT:
            # the microsecond clock: one superloop pass per read. A read that stops the CPU may be
            # executed again when it resumes, so the read after a stop does not advance the time.
            if self._clock_read_stopped:
                self._clock_read_stopped = False
            else:
                self._tick(self._jump_us or self.loop_quantum_us)
                self._jump_us = 0
                if self.virtual_us >= self._target_us or self._halted:
                    self._clock_read_stopped = True
                    uc.emu_stop()
            self._clock_us = self.virtual_us
            return self.virtual_us & 0xFFFF
        if address in (TIM2 + TIM_CNT, TIM5 + TIM_CNT):
            return self._encoder_count(address - TIM_CNT)
        if address == DMA_RX_NDTR:
            # the firmware takes the bytes in the ring now: its commands count from this pass's clock
            self._commands.extend((seq, self._clock_us * 1e-6) for seq in self._in_ring)
            self._in_ring.clear()
            size_bytes = self._rx_ring[1] if self._rx_ring else value
            return size_bytes - self._rx_position
        if address == DMA_TX_CR:
            if value & DMA_CR_EN and self.virtual_us >= self._tx_busy_until_us:
                value &= ~DMA_CR_EN   # transfer complete: the hardware clears EN
                self._registers[address] = value
            return value
        if address == RCC_CR:
            return value | (value & ((1 << 16) | (1 << 24))) << 1 | 0b11   # HSERDY, PLLRDY follow HSEON, PLLON
        if address == RCC_CFGR:
            return (value & ~0b1100) | (value & 0b11) << 2                 # SWS follows SW
        if address == GPIOC_IDR:
            return (1 << PIN_ESTOP) if self.estop_button else 0            # open button: pulled up
        if address == ADC1_DR:
            volts = self.bus_voltage_v / VBUS_DIVIDER
            return max(0, min(4095, round(volts / ADC_FULL_SCALE_V * 4095)))
        if address == USART1_SR:
            return 0xC0                                                     # TXE, TC
        if address == IWDG_SR:
            return 0
        return value

    def _mmio_write(self, uc, offset: int, value: int) -> None:
        address = PERIPHERAL_BASE + offset
        if address == GPIOE_BSRR:
            odr = self._registers.get(GPIOE_ODR, 0)
            self._registers[GPIOE_ODR] = (odr | (value & 0xFFFF)) & ~(value >> 16)
            self._note_enables()
            return
        if address in (TIM2 + TIM_CNT, TIM5 + TIM_CNT):
            timer = address - TIM_CNT
            self._encoder_base[timer] = 0
            self._encoder_base[timer] = (value - self._encoder_count(timer)) & 0xFFFFFFFF
            return
        if address == IWDG_KR:
            if value == 0xCCCC:
                self._iwdg_running = True
            if value in (0xCCCC, 0xAAAA):
                self._iwdg_refreshed_us = self.virtual_us
            return
        if address == DMA_RX_CR and value & DMA_CR_EN:
            self._rx_ring = (self._registers.get(DMA_RX_M0AR, 0), self._registers.get(DMA_RX_NDTR, 0) & 0xFFFF)
            self._rx_position = 0
        if address == DMA_TX_CR and value & DMA_CR_EN:
            self._start_transmission()
        self._registers[address] = value
        if address in (IWDG_PR, IWDG_RLR):
            self._update_iwdg_timeout()

    def _note_enables(self) -> None:
        armed = self.armed
        if armed != self._was_armed:
            self._was_armed = armed
            self.record_event('armed' if armed else 'disarmed', 'bridge enables')

    # --- the host link ------------------------------------------------------------------------

    def _start_transmission(self) -> None:
        length = self._registers.get(DMA_TX_NDTR, 0) & 0xFFFF
        chunk = bytes(self._uc.mem_read(self._registers.get(DMA_TX_M0AR, 0), length))
        self._tx_busy_until_us = self.virtual_us + math.ceil(length * BITS_PER_BYTE * 1e6 / self.baud)
        self._tx += chunk
        for frame in self._board_frames.feed(chunk):
            self.tx_frames += 1
            if frame.msg_type != Telemetry.TYPE_ID or self.telemetry_log is not None:   # 9 in 10: decode only if kept
                self._observe(decode_message(frame))

    @property
    def tx_overflows(self) -> int:
        """Frames the firmware dropped (its seq advances for them): gaps in what it sent."""
        return self._board_frames.counters.sequence_gaps

    def take_output(self, max_bytes: int) -> bytes:
        chunk = bytes(self._tx[:max_bytes])
        del self._tx[:max_bytes]
        return chunk

    def discard_output(self) -> None:
        self._tx.clear()

    def receive(self, data: bytes, now_s: float) -> None:
        """Host bytes arriving at board time now_s (after advance(now_s)): into the DMA ring."""
        self.advance(now_s)
        if self._rx_ring is None:
            return   # no receiver set up yet (booting): the bytes are lost, as on the wire
        address, size = self._rx_ring
        for i, byte in enumerate(data):
            self._uc.mem_write(address + (self._rx_position + i) % size, bytes([byte]))
        self._rx_position = (self._rx_position + len(data)) % size
        for frame in self.decoder.feed(data):
            if frame.version != PROTOCOL_VERSION:
                continue
            message = decode_message(frame)
            if isinstance(message, (Heartbeat, WheelTorqueCommand, WheelDutyCommand)):
                self._in_ring.append(frame.seq)
            if message is not None and self.on_message is not None:
                self.on_message(message, self.now_s)

    # --- what the firmware said ---------------------------------------------------------------

    def record_event(self, kind: str, detail: str = '', t_s: float | None = None) -> None:
        event = BoardEvent(self.now_s if t_s is None else t_s, kind, detail)
        self.events.append(event)
        if self.on_event is not None:
            self.on_event(event)

    def _observe(self, message: Message | None) -> None:
        if isinstance(message, Telemetry):
            if self.telemetry_log is not None:
                self.telemetry_log.append(message)
        elif isinstance(message, Status):
            self._observe_status(message)
        elif isinstance(message, Ack):
            self.acks.append(message)
            if message.result:
                self._commands = deque(((seq, t) for seq, t in self._commands if seq != message.acked_seq),
                                       maxlen=self._commands.maxlen)
                self.record_event('nack', f'type 0x{message.acked_type:02x} seq {message.acked_seq}: '
                                          f'{message.result.name}')
        elif isinstance(message, Hello):
            self.record_event('hello', f'protocol {message.protocol_version}, firmware '
                                       f'{".".join(map(str, message.firmware_version))}, board 0x{message.board_id:08x}')

    def _observe_status(self, status: Status) -> None:
        previous, self._last_status = self._last_status, status
        self.statuses.append(status)
        t_s = status.timestamp_us * 1e-6
        if previous is None:
            return
        if status.watchdog_trips > previous.watchdog_trips:
            last_s = self.last_valid_command_s(t_s)
            self.watchdog_trips.append(WatchdogTrip(t_s, last_s))
            self.record_event('watchdog_trip', f'last valid command at {last_s:.6f} s', t_s)
        latched = StatusFlag.ESTOP_LATCHED
        if status.flags & latched and not previous.flags & latched:
            self.record_event('estop_latched', '', t_s)
        if previous.flags & latched and not status.flags & latched:
            self.record_event('estop_reset', '', t_s)
        configuration = (status.control_mode, status.watchdog_ms, status.telemetry_hz)
        if configuration != (previous.control_mode, previous.watchdog_ms, previous.telemetry_hz):
            self.record_event('configured', f'{ControlMode(status.control_mode).name}, watchdog {status.watchdog_ms} '
                                            f'ms, telemetry {status.telemetry_hz} Hz', t_s)

    def last_valid_command_s(self, before_s: float = math.inf) -> float:
        """Board time (the firmware's clock when it took the bytes from its ring) of the last HEARTBEAT
        or wheel command before before_s that it did not NACK (a wheel command ignored while disarmed is
        not told apart: it cannot trip anything)."""
        return max((t for _, t in self._commands if t <= before_s), default=-math.inf)

    @property
    def control_mode(self) -> ControlMode | None:
        return ControlMode(self._last_status.control_mode) if self._last_status else None


class RealTimeBoard(MockBoard):
    """MockBoard for the emulated firmware. MockBoard replays a late interval in full before it reads the
    host's bytes again, which the Python model does in microseconds; the emulator needs a fifth to a
    third of the interval itself, so on an overloaded machine a replay could outlast the firmware's
    watchdog without a heartbeat delivered. Here a backlog beyond MAX_CATCH_UP_S is skipped instead
    (EmulatedBoardFirmware.skip: the plant moves on, the firmware runs a pass every 40 ms, as a
    stalling loop would),
    so board time stays real time and host bytes are never held back longer. Each skip is a `cpu_skip`
    event at the board time it starts; the total is `skipped_s` (a `cpu_skipped` event at the end)."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.skipped_s = 0.0

    def service(self, now_s: float | None = None) -> None:
        with self.lock:
            now_s = self._clock() if now_s is None else now_s
            excess = now_s - self._last_service_s - MAX_CATCH_UP_S
            if excess > 0:
                # the host's bytes of the gap first (into the DMA ring, which runs while the CPU stalls),
                # so the firmware handles them when it resumes instead of missing them for the gap
                if self.plugged and now_s >= self._stall_until_s:
                    self._rx_budget = self._bytes_per_s * MAX_BURST_S
                    self._read(self.board_time(self._last_service_s))
                # each skip is reported where it starts, so a test can tell which interval it spoils
                self.firmware.record_event('cpu_skip', f'{excess:.4f} s')
                self.firmware.skip(excess)
                self._last_service_s += excess
                self.skipped_s += excess
            super().service(now_s)

    def stop(self) -> None:
        super().stop()
        if self.skipped_s > 0:
            self.firmware.record_event('cpu_skipped', f'{self.skipped_s:.3f} s of firmware execution skipped '
                                                      '(the emulator fell behind real time)')


def _parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog='run_emulated', description=(
        'Run the motor-board firmware image on an emulated STM32F407 behind a pseudo-terminal, a drop-in '
        'for mock_board. Prints the device path on the first line, then the board events. '
        'SIGUSR1: unplug for --unplug-s; SIGUSR2: toggle the e-stop button.'))
    parser.add_argument('--link', help='make this path a symbolic link to the pty (like /dev/serial/by-id/...)')
    parser.add_argument('--scenario', default='nominal', choices=sorted(SCENARIOS), help='simulated plant')
    parser.add_argument('--seed', type=int, default=0, help='seed of the scenario\'s torque disturbance')
    parser.add_argument('--initial-pose', type=float, nargs=3, metavar=('X_M', 'Y_M', 'YAW_RAD'),
                        help='start pose of the simulated robot')
    parser.add_argument('--baud', type=int, default=DEFAULT_BAUD, help='line rate of the USART and the pty')
    parser.add_argument('--bus-voltage', type=float, default=DEFAULT_BUS_VOLTAGE_V, help='motor supply [V]')
    parser.add_argument('--count-offset', type=int, default=0, help='encoder counts at boot')
    parser.add_argument('--elf', default=str(DEFAULT_ELF), help='the firmware image (make -C firmware)')
    parser.add_argument('--unplug-s', type=float, default=1.0, help='how long SIGUSR1 unplugs the board [s]')
    parser.add_argument('--log-commands', action='store_true',
                        help='print every wheel command received, with the CLOCK_MONOTONIC time it was delivered')
    return parser.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    """`firmware/run_emulated`: the firmware on a pseudo-terminal, like `mock_board --link PATH`."""
    args = _parse_args(argv)
    try:
        firmware = EmulatedBoardFirmware(args.elf, scenario=args.scenario, seed=args.seed,
                                         initial_pose=tuple(args.initial_pose) if args.initial_pose else None,
                                         bus_voltage_v=args.bus_voltage, count_offset=args.count_offset,
                                         baud=args.baud)
        board = RealTimeBoard(args.link, baud=args.baud, firmware=firmware)
    except (ValueError, OSError) as error:
        print(f'error: {error}', flush=True)
        return 2
    try:
        os.nice(-5)   # the board is the real-time part of a test rig: ahead of the host's processes (root only)
    except PermissionError:
        pass
    return serve(board, unplug_s=args.unplug_s, log_commands=args.log_commands)


if __name__ == '__main__':
    raise SystemExit(main())
