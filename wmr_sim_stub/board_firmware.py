"""The STM32F407 motor board's firmware contract (docs/protocol.md §6) as a pure state machine.

`BoardFirmware` runs on board time, which the caller passes in (so tests step it by hand): nothing
moves until a HEARTBEAT arm=1 arms it, the watchdog zeroes the targets and disarms after `watchdog_ms`
without a valid command, the e-stop (button or ESTOP) latches until ESTOP_RESET, CONFIGURE only while
disarmed, ACK/NACK as §5.3 says, TELEMETRY at `telemetry_hz` and STATUS at 1 Hz and on every change.
The robot is the simulator core (wmr_sim_stub.plant.Simulator, any scenario) stepped one control
period at a time with the torque targets held; the encoder counts are its quantised wheel angles, the
motor currents τ / (k_t·G). No rclpy, no I/O: wmr_sim_stub.mock_board puts it on a pseudo-terminal.
"""
from __future__ import annotations

import math
from collections import deque
from typing import Callable, NamedTuple

from wmr_control.model import RobotParams, load_robot_params
from wmr_hw_bridge.framing import PROTOCOL_VERSION, SEQ_MODULO, Frame, FrameDecoder
from wmr_hw_bridge.messages import (
    TELEMETRY_HZ_RANGE,
    WATCHDOG_MS_RANGE,
    Ack,
    AckResult,
    Capability,
    Configure,
    ControlMode,
    EStop,
    EStopReset,
    FaultFlag,
    Heartbeat,
    Hello,
    Message,
    Ping,
    Status,
    StatusFlag,
    Telemetry,
    WheelDutyCommand,
    WheelTorqueCommand,
    encode_message,
)
from wmr_hw_bridge.motor_model import MotorParams, load_motor_params, wheel_torque_nm
from wmr_sim_stub.plant import Scenario, Simulator, scenario_by_name

DEFAULT_TELEMETRY_HZ = 500
DEFAULT_CONTROL_PERIOD_S = 0.001   # the firmware's control loop: torque targets held this long
DEFAULT_BUS_VOLTAGE_V = 24.0
STATUS_PERIOD_S = 1.0
TX_BUFFER_BYTES = 4096             # the firmware's transmit buffer; a frame that does not fit is dropped
BITS_PER_BYTE = 10                 # 8N1: start + 8 data + stop
MAX_BURST_S = 0.05                 # a late pass may move what the line carried meanwhile, up to this long
CATCH_UP_SLICE_S = 0.005           # ... replayed in slices this long (see MockBoard.service)
EVENT_LOG_LENGTH = 1000            # events and watchdog trips kept for tests and the process (the oldest go)
NACK_RATE_PER_S = 100.0            # refusals answered at most this often (a token bucket) ...
NACK_BURST = 20                    # ... with this burst: a flood of bad frames cannot crowd out TELEMETRY
ALWAYS_ANSWERED = (EStop.TYPE_ID, EStopReset.TYPE_ID, Configure.TYPE_ID)   # requests: exactly one ACK each
FIRMWARE_VERSION = (0, 1, 0)
MOCK_BOARD_ID = 0x4D4F434B         # 'MOCK'
BOTH_MODES = Capability.TORQUE_MODE | Capability.DUTY_MODE
SELF_CLEARING_FAULTS = FaultFlag.UNDERVOLTAGE | FaultFlag.OVERVOLTAGE   # the rest latch (§5.2)
HOST_MESSAGES = {cls.TYPE_ID: cls for cls in (Heartbeat, WheelTorqueCommand, WheelDutyCommand, EStop, EStopReset,
                                               Configure, Ping)}
WHEEL_COMMANDS = (WheelTorqueCommand.TYPE_ID, WheelDutyCommand.TYPE_ID)
_INT32_RANGE = 1 << 32


def _int32(value: int) -> int:
    return (value + (1 << 31)) % _INT32_RANGE - (1 << 31)


class BoardEvent(NamedTuple):
    """Something the board did, at board time t_s (seconds since boot)."""

    t_s: float
    kind: str      # boot, armed, disarmed, watchdog_trip, estop_latched, estop_reset, configured, nack, ...
    detail: str


class WatchdogTrip(NamedTuple):
    t_s: float             # board time of the control step that zeroed the targets
    last_command_s: float  # board time the last valid command arrived


class _WheelScript(NamedTuple):
    start_s: float
    duration_s: float
    ticks: tuple[int, int]   # left, right


class BoardFirmware:
    """The board's firmware (docs/protocol.md §6) with the simulator as its robot; pure, board time injected.

    Feed host bytes with `receive(data, t)`, advance the robot and the schedules with `advance(t)`,
    collect the bytes to send with `take_output(n)`; t is board time in seconds, never decreasing.
    """

    def __init__(self, robot: RobotParams | None = None, motor: MotorParams | None = None, *,
                 scenario: str | Scenario = 'nominal', seed: int = 0,
                 initial_pose: tuple[float, float, float] | None = None,
                 control_period_s: float = DEFAULT_CONTROL_PERIOD_S, telemetry_hz: int = DEFAULT_TELEMETRY_HZ,
                 bus_voltage_v: float = DEFAULT_BUS_VOLTAGE_V, capabilities: Capability = BOTH_MODES,
                 count_offset: int = 0, board_id: int = MOCK_BOARD_ID,
                 on_event: Callable[[BoardEvent], None] | None = None,
                 on_message: Callable[[Message, float], None] | None = None) -> None:
        self.robot = robot if robot is not None else load_robot_params()
        self.motor = motor if motor is not None else load_motor_params()
        scenario = scenario_by_name(scenario) if isinstance(scenario, str) else scenario
        self.sim = Simulator(self.robot, scenario, seed=seed, control_period_s=control_period_s,
                             max_substep_s=min(0.001, control_period_s), initial_pose=initial_pose)
        low, high = TELEMETRY_HZ_RANGE
        if isinstance(telemetry_hz, bool) or not isinstance(telemetry_hz, int) or not low <= telemetry_hz <= high:
            raise ValueError(f'telemetry_hz must be an integer in [{low}, {high}], got {telemetry_hz!r}')
        if not (math.isfinite(bus_voltage_v) and bus_voltage_v > 0):
            raise ValueError(f'bus_voltage_v must be finite and > 0, got {bus_voltage_v!r}')
        self.capabilities = Capability(capabilities)
        if not self.capabilities:
            raise ValueError('the board needs at least one control mode')
        self.bus_voltage_v = float(bus_voltage_v)
        self.count_offset = int(count_offset)
        self.board_id = board_id
        self.on_event = on_event
        self.on_message = on_message
        self._tick_rad = 2 * math.pi / self.robot.encoder_ticks_per_rev
        self._amps_per_nm = 1.0 / (self.motor.torque_constant_nm_per_a * self.motor.gear_ratio)
        # configuration (CONFIGURE), at power-up: TORQUE if there is a current loop
        self.control_mode = ControlMode.TORQUE if self.capabilities & Capability.TORQUE_MODE else ControlMode.DUTY
        self.watchdog_ms = 200
        self.telemetry_hz = telemetry_hz
        # state
        self.now_s = 0.0               # latest board time seen (step or reception)
        self.steps = 0
        self.armed = False
        self.estop_latched = False
        self.estop_button = False
        self.watchdog_tripped = False
        self.fault_condition = FaultFlag(0)   # causes present now
        self.latched_faults = FaultFlag(0)
        self.targets = (0.0, 0.0)      # left, right: N·m (TORQUE) or duty (DUTY)
        self.motor_torque_nm = (0.0, 0.0)   # what the drives applied in the last step (before disturbance)
        self.last_valid_command_s = -math.inf
        # records for tests and the process's output
        self.events: deque[BoardEvent] = deque(maxlen=EVENT_LOG_LENGTH)
        self.watchdog_trips: deque[WatchdogTrip] = deque(maxlen=EVENT_LOG_LENGTH)
        self.watchdog_trip_count = 0
        self.telemetry_log: list[Telemetry] | None = None   # set to [] to keep every TELEMETRY sent
        # link
        self.decoder = FrameDecoder()
        self.rx_unknown_types = self.rx_rejected = 0
        self.tx_frames = self.tx_overflows = 0
        self.nacks_suppressed = 0      # refusals not answered (rate limit), still counted in rx_rejected
        self._nack_tokens = float(NACK_BURST)
        self._nack_refill_s = 0.0
        self._tx = bytearray()
        self._seq = 0
        self._next_telemetry_s = 1.0 / telemetry_hz
        self._next_status_s = 0.0
        self._status_key: tuple | None = None
        self._completed_script_ticks = [0, 0]
        self._script: _WheelScript | None = None
        self._boot()

    # --- output -------------------------------------------------------------------------------

    def _boot(self) -> None:
        self._tx += b'\x00'   # end whatever the host's receiver holds (§2)
        self._queue(Hello(PROTOCOL_VERSION, FIRMWARE_VERSION, self.board_id, self.capabilities))
        self.record_event('boot', f'mode {self.control_mode.name}, telemetry {self.telemetry_hz} Hz')

    def _queue(self, message: Message) -> None:
        """Frame a message into the transmit buffer. The seq advances even when the buffer is full and
        the frame is dropped, so the host sees the loss as a sequence gap."""
        wire = encode_message(message, self._seq)
        self._seq = (self._seq + 1) % SEQ_MODULO
        if len(self._tx) + len(wire) > TX_BUFFER_BYTES:
            self.tx_overflows += 1
            return
        self._tx += wire
        self.tx_frames += 1

    def take_output(self, max_bytes: int) -> bytes:
        """Up to max_bytes of what the board has to send, in order."""
        chunk = bytes(self._tx[:max_bytes])
        del self._tx[:max_bytes]
        return chunk

    def discard_output(self) -> None:
        """Nobody is listening (USB host gone): the frames waiting to be sent are lost."""
        self._tx.clear()

    def record_event(self, kind: str, detail: str = '', t_s: float | None = None) -> None:
        """Log an event at board time t_s (default: the latest board time seen)."""
        event = BoardEvent(self.now_s if t_s is None else t_s, kind, detail)
        self.events.append(event)
        if self.on_event is not None:
            self.on_event(event)

    # --- flags --------------------------------------------------------------------------------

    @property
    def flags(self) -> StatusFlag:
        flags = StatusFlag(0)
        if self.estop_button:
            flags |= StatusFlag.ESTOP_BUTTON
        if self.estop_latched:
            flags |= StatusFlag.ESTOP_LATCHED
        if self.armed:
            flags |= StatusFlag.ARMED
        if self.watchdog_tripped:
            flags |= StatusFlag.WATCHDOG_TRIPPED
        if self.control_mode is ControlMode.DUTY:
            flags |= StatusFlag.DUTY_MODE
        return flags

    @property
    def faults(self) -> FaultFlag:
        return self.fault_condition | self.latched_faults

    def _may_arm(self) -> bool:
        return not (self.estop_latched or self.estop_button or self.faults)

    def _disarm(self, reason: str) -> None:
        self.targets = (0.0, 0.0)
        if self.armed:
            self.armed = False
            self.record_event('disarmed', reason)

    def _latch_estop(self, reason: str) -> None:
        self._disarm(f'e-stop: {reason}')
        if not self.estop_latched:
            self.estop_latched = True
            self.record_event('estop_latched', reason)

    def _status_now(self, force: bool = False) -> None:
        """STATUS at once after any change of flags, faults or configuration, and every second."""
        key = (self.flags, self.faults, self.control_mode, self.watchdog_ms, self.telemetry_hz)
        if not force and key == self._status_key and self.now_s < self._next_status_s:
            return
        self._status_key = key
        self._next_status_s = self.now_s + STATUS_PERIOD_S
        counters = self.decoder.counters
        self._queue(Status(round(self.now_s * 1e6) % _INT32_RANGE, self.control_mode, self.watchdog_ms,
                           self.telemetry_hz, key[0], key[1], counters.frames, counters.crc_errors,
                           counters.framing_errors, counters.sequence_gaps, self.rx_unknown_types,
                           self.rx_rejected, self.watchdog_trip_count))

    # --- time ---------------------------------------------------------------------------------

    def advance(self, now_s: float) -> None:
        """Run the control loop up to board time now_s: watchdog, one simulator step per control
        period with the targets held, TELEMETRY and STATUS when due."""
        period = self.sim.control_period_s
        watchdog_s = self.watchdog_ms / 1000
        while (self.steps + 1) * period <= now_s + 1e-12:
            t_s = self.steps * period
            if self.armed and t_s - self.last_valid_command_s >= watchdog_s:
                self._trip_watchdog(t_s)
            left, right = self._drive_torques()
            self.sim.step(left, right)
            self.steps += 1
            self.now_s = max(self.now_s, self.steps * period)
            self._after_step(self.steps * period)

    def _trip_watchdog(self, t_s: float) -> None:
        self.watchdog_trips.append(WatchdogTrip(t_s, self.last_valid_command_s))
        self.watchdog_trip_count += 1
        self.watchdog_tripped = True
        self.targets = (0.0, 0.0)
        self.armed = False
        self.record_event('watchdog_trip', f'last valid command at {self.last_valid_command_s:.6f} s', t_s)

    def _drive_torques(self) -> tuple[float, float]:
        """The wheel torques the drives make this step, as the firmware's drive does (firmware/core/wmr_drive.c):
        the current limit, then the bus voltage against the back-EMF at the present wheel rate (duty within
        ±1). TORQUE: the target torque within both; DUTY: the motor model's torque for the duty, within the
        current limit. So the mock robot cannot outrun the real motor's no-load rate (config/motor.yaml)."""
        if not self.armed:
            self.motor_torque_nm = (0.0, 0.0)
            return self.motor_torque_nm
        wheels = self.sim.wheels()
        limit, bus_v = self.robot.torque_limit_nm, self.bus_voltage_v
        torques = []
        for target, rate in zip(self.targets, (wheels.rate_left_rad_s, wheels.rate_right_rad_s)):
            if self.control_mode is ControlMode.TORQUE:
                torque = min(max(target, -limit), limit)
                torque = min(max(torque, wheel_torque_nm(self.motor, -bus_v, rate)), wheel_torque_nm(self.motor, bus_v, rate))
            else:
                torque = min(max(wheel_torque_nm(self.motor, target * bus_v, rate), -limit), limit)
            torques.append(torque)
        self.motor_torque_nm = tuple(torques)
        return self.motor_torque_nm

    def _after_step(self, t_s: float) -> None:
        if self.faults and self.armed:
            self._disarm(f'fault {self.faults!r}')
        script = self._script
        if script is not None and t_s >= script.start_s + script.duration_s:
            self._completed_script_ticks = [done + ticks for done, ticks in zip(self._completed_script_ticks, script.ticks)]
            self._script = None
        if t_s >= self._next_telemetry_s - 1e-9:
            self._queue(self._telemetry(t_s))
            period = 1.0 / self.telemetry_hz
            self._next_telemetry_s += period
            if self._next_telemetry_s <= t_s:
                self._next_telemetry_s = t_s + period
        self._status_now()

    def _telemetry(self, t_s: float) -> Telemetry:
        wheels = self.sim.wheels()
        extra_ticks = list(self._completed_script_ticks)
        extra_rates = [0.0, 0.0]
        script = self._script
        if script is not None:
            fraction = min(1.0, max(0.0, (t_s - script.start_s) / script.duration_s))
            for i, ticks in enumerate(script.ticks):
                extra_ticks[i] += math.floor(ticks * fraction)
                extra_rates[i] = ticks * self._tick_rad / script.duration_s
        counts = [_int32(round(angle / self._tick_rad) + self.count_offset + extra)
                  for angle, extra in zip((wheels.angle_left_rad, wheels.angle_right_rad), extra_ticks)]
        left_nm, right_nm = self.motor_torque_nm
        telemetry = Telemetry(round(t_s * 1e6) % _INT32_RANGE, counts[0], counts[1],
                              wheels.rate_left_rad_s + extra_rates[0], wheels.rate_right_rad_s + extra_rates[1],
                              left_nm * self._amps_per_nm, right_nm * self._amps_per_nm, self.bus_voltage_v,
                              self.flags, self.faults)
        if self.telemetry_log is not None:
            self.telemetry_log.append(telemetry)
        return telemetry

    # --- input --------------------------------------------------------------------------------

    def receive(self, data: bytes, now_s: float) -> None:
        """Bytes from the host, arrived at board time now_s."""
        self.now_s = max(self.now_s, now_s)
        for frame in self.decoder.feed(data):
            self._handle(frame)
            self._status_now()

    def _answer(self, frame: Frame, result: AckResult) -> bool:
        """ACK a request; a NACK of anything else only while the rate limit allows (docs/protocol.md §6.4)."""
        if result != AckResult.OK and frame.msg_type not in ALWAYS_ANSWERED:
            self._nack_tokens = min(float(NACK_BURST), self._nack_tokens
                                    + (self.now_s - self._nack_refill_s) * NACK_RATE_PER_S)
            self._nack_refill_s = self.now_s
            if self._nack_tokens < 1.0:
                self.nacks_suppressed += 1
                return False
            self._nack_tokens -= 1.0
        self._queue(Ack(frame.seq, frame.msg_type, result))
        return True

    def _refuse(self, frame: Frame, result: AckResult) -> None:
        """NACK a frame (counted in rx_rejected); a refused wheel command also zeroes the targets."""
        self.rx_rejected += 1
        answered = self._answer(frame, result)
        if frame.msg_type in WHEEL_COMMANDS:
            self.targets = (0.0, 0.0)
        if answered:   # a suppressed NACK is only counted: a flood must not flood the event log either
            self.record_event('nack', f'type 0x{frame.msg_type:02x} seq {frame.seq}: {result.name}')

    def _handle(self, frame: Frame) -> None:
        cls = HOST_MESSAGES.get(frame.msg_type)
        if cls is None:
            self.rx_unknown_types += 1
            self._answer(frame, AckResult.UNKNOWN_TYPE)
            return
        if frame.version != PROTOCOL_VERSION:
            self._refuse(frame, AckResult.VERSION_MISMATCH)
            return
        layout = getattr(cls, 'LAYOUT', None)
        if len(frame.payload) != (layout.size if layout is not None else 0):
            self._refuse(frame, AckResult.BAD_LENGTH)
            return
        try:
            message = cls.unpack(frame.payload)
        except ValueError:
            self._refuse(frame, AckResult.BAD_VALUE)
            return
        if self.on_message is not None:
            self.on_message(message, self.now_s)
        if isinstance(message, Heartbeat):
            self._on_heartbeat(message)
        elif isinstance(message, (WheelTorqueCommand, WheelDutyCommand)):
            self._on_wheel_command(message, frame)
        elif isinstance(message, EStop):
            self._latch_estop('ESTOP message')
            self._answer(frame, AckResult.OK)
        elif isinstance(message, EStopReset):
            self._on_estop_reset(frame)
        elif isinstance(message, Configure):
            self._on_configure(message, frame)
        else:
            self._queue(Hello(PROTOCOL_VERSION, FIRMWARE_VERSION, self.board_id, self.capabilities))

    def _on_heartbeat(self, heartbeat: Heartbeat) -> None:
        self.last_valid_command_s = self.now_s
        if not heartbeat.arm:
            self._disarm('HEARTBEAT arm=0')
        elif not self.armed and self._may_arm():
            self.armed = True
            self.targets = (0.0, 0.0)
            self.watchdog_tripped = False
            self.record_event('armed')

    def _on_wheel_command(self, command: WheelTorqueCommand | WheelDutyCommand, frame: Frame) -> None:
        if not self.armed:
            self.rx_rejected += 1   # ignored while disarmed, no NACK (§6.1)
            return
        if isinstance(command, WheelTorqueCommand):
            mode, values, limit = ControlMode.TORQUE, (command.left_nm, command.right_nm), self.robot.torque_limit_nm
        else:
            mode, values, limit = ControlMode.DUTY, (command.left, command.right), 1.0
        if mode is not self.control_mode:
            self._refuse(frame, AckResult.WRONG_MODE)
        elif not all(math.isfinite(v) and abs(v) <= limit for v in values):
            self._refuse(frame, AckResult.BAD_VALUE)
        else:
            self.targets = values
            self.last_valid_command_s = self.now_s

    def _on_estop_reset(self, frame: Frame) -> None:
        if self.estop_button:
            self._refuse(frame, AckResult.ESTOP_BUTTON_PRESSED)
        elif self.fault_condition & ~SELF_CLEARING_FAULTS:
            self._refuse(frame, AckResult.FAULT_ACTIVE)
        else:
            self.estop_latched = False
            self.watchdog_tripped = False
            self.latched_faults &= self.fault_condition
            self._answer(frame, AckResult.OK)
            self.record_event('estop_reset')

    def _on_configure(self, configure: Configure, frame: Frame) -> None:
        mode_capability = Capability.TORQUE_MODE if configure.control_mode is ControlMode.TORQUE else Capability.DUTY_MODE
        if self.armed:
            self._refuse(frame, AckResult.REFUSED_WHILE_ARMED)
        elif not (WATCHDOG_MS_RANGE[0] <= configure.watchdog_ms <= WATCHDOG_MS_RANGE[1]
                  and TELEMETRY_HZ_RANGE[0] <= configure.telemetry_hz <= TELEMETRY_HZ_RANGE[1]):
            self._refuse(frame, AckResult.BAD_VALUE)
        elif not self.capabilities & mode_capability:
            self._refuse(frame, AckResult.UNSUPPORTED_MODE)
        else:
            self.control_mode = configure.control_mode
            self.watchdog_ms = configure.watchdog_ms
            self.telemetry_hz = configure.telemetry_hz
            self._next_telemetry_s = self.now_s + 1.0 / self.telemetry_hz
            self._answer(frame, AckResult.OK)
            self.record_event('configured', f'{configure.control_mode.name}, watchdog {configure.watchdog_ms} ms, '
                                            f'telemetry {configure.telemetry_hz} Hz')

    # --- the board's hardware, for tests --------------------------------------------------------

    def press_estop_button(self) -> None:
        self.estop_button = True
        self._latch_estop('button')
        self._status_now()

    def release_estop_button(self) -> None:
        self.estop_button = False
        self._status_now()

    def set_fault_condition(self, faults: FaultFlag) -> None:
        """The fault causes present now (FaultFlag(0): none). Latching ones stay until ESTOP_RESET."""
        self.fault_condition = FaultFlag(faults)
        self.latched_faults |= self.fault_condition & ~SELF_CLEARING_FAULTS
        if self.faults:
            self._disarm(f'fault {self.faults!r}')
        self._status_now()

    def spin_wheels(self, left_revolutions: float, right_revolutions: float, duration_s: float) -> None:
        """Test mode: turn the encoders by exactly these revolutions over duration_s from now, at
        constant rates, on top of the simulated wheels (the simulated robot does not move for it)."""
        ticks = []
        for name, revolutions in (('left', left_revolutions), ('right', right_revolutions)):
            count = revolutions * self.robot.encoder_ticks_per_rev
            if not math.isfinite(count) or count != round(count):
                raise ValueError(f'{name}_revolutions must be whole encoder ticks, got {revolutions!r}')
            ticks.append(int(round(count)))
        if not (math.isfinite(duration_s) and duration_s > 0):
            raise ValueError(f'duration_s must be finite and > 0, got {duration_s!r}')
        if self._script is not None:
            raise ValueError('the wheels are already following a script')
        self._script = _WheelScript(self.now_s, float(duration_s), (ticks[0], ticks[1]))
