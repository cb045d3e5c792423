"""The hw_bridge's decisions without ROS or I/O: handshake, arming, heartbeat, stale commands, telemetry.

The node (bridge_node.py) hands in what arrives, stamped with its steady clock, and the core sends
through the `send` callable it was given (LinkManager.send), so every rule below is unit-tested with
injected time. docs/protocol.md §6 is the board's side of the contract, docs/hw_bridge.md the host's.

* **Handshake** on every (re)connect: HEARTBEAT arm=0 (a board still armed from before a quick replug
  disarms at once), PING -> HELLO (protocol version 1 and the capability of the configured mode, or the
  board is refused and never driven), CONFIGURE (mode, watchdog, telemetry rate) -> ACK OK. Unanswered
  requests are repeated every `handshake_retry_s`.
* **Arming**: HEARTBEAT arm=1 only while configured, with no e-stop latched and no fault, and only once a
  command has arrived since the last event that disarmed (or may have disarmed) the board: a (re)connect,
  a board restart, the board dropping ARMED by itself (watchdog, e-stop, fault). So after a link loss,
  a watchdog trip or an e-stop reset the wheels move again only on a fresh command.
* **Heartbeat** at the fixed rate `heartbeat_hz` (≥ 20 Hz, two or more per watchdog period); while
  arming is wanted each heartbeat also carries the present wheel target, so a lost command frame costs
  one heartbeat period.
* **Stale command**: a command received more than the command time-out ago (steady clock), or stamped
  that much before it arrived, is replaced by zero torque, sent at once, and the heartbeats disarm the
  board until a fresh command. The time-out is `command_timeout_s`, never longer than the board's
  watchdog period: no heartbeat carries a target older than that, so host silence stops the board.
* **Silent board**: no TELEMETRY for `telemetry_timeout_s` withdraws arming (zero target, heartbeats
  arm=0) until telemetry returns and a fresh command arrives.
* **Duty mode**: the torque target becomes a duty through the motor model (§7.1) at the last measured
  wheel rate and bus voltage, sent again after every TELEMETRY (the back-EMF changes with the rate).
  Zero torque (and every stale, refused or disarmed state) is duty 0; the back-EMF feed-forward only
  comes with a fresh non-zero command, in proportion to it below `duty_feedforward_full_nm`.
* **Telemetry** -> odometry (WheelOdometry, exact arcs from the counts), twist from the board's wheel
  rates, joint efforts from the measured motor currents (τ = k_t·G·I), board time mapped to host time
  (BoardClock). Without telemetry nothing is published: odometry stops, it is never extrapolated. A
  sample with a rate, bus voltage or encoder step outside the drive's physical limits is dropped,
  counted, reported as ERROR and gives zero torque until a plausible sample arrives.
* **HELLO**: a board's boot HELLO is its first frame (seq 0): a restart. A HELLO with another seq
  answers one of our PINGs; once identified, late answers to repeated PINGs are ignored and counted.
"""
from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field, replace
from typing import Callable, NamedTuple

from wmr_common.health import Level
from wmr_common.parameters import FLOAT, INT, STR, Param, by_name, check_fields, require_number
from wmr_control.model import ROBOT_PARAMETERS

from .framing import PROTOCOL_VERSION
from .messages import (
    TELEMETRY_HZ_RANGE,
    WATCHDOG_MS_RANGE,
    Ack,
    AckResult,
    Capability,
    Configure,
    ControlMode,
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
)
from .motor_model import DriveLimits, MotorParams, duty_for_torque, load_drive_limits, wheel_torque_from_current_nm
from .wheel_odometry import ImplausibleStep, OdometryEstimate, WheelOdometry, wrapping_delta

MIN_HEARTBEAT_HZ = 20.0      # docs/protocol.md §4.1: heartbeats at most 50 ms apart
CONTROL_MODES = {'torque': ControlMode.TORQUE, 'duty': ControlMode.DUTY}
REQUIRED_CAPABILITY = {ControlMode.TORQUE: Capability.TORQUE_MODE, ControlMode.DUTY: Capability.DUTY_MODE}
US_PER_S = 1_000_000
MAX_TELEMETRY_TIMEOUT_S = 0.5
IMPLAUSIBLE_REPORT_S = 1.0   # diagnostics stay ERROR this long after a refused sample, so it is seen


MAX_COMMAND_TIMEOUT_S = 0.5
"""Upper bound of command_timeout_s: an older command must never drive the wheels (issue 10.3)."""
BRIDGE_PARAMETERS = (
    Param('control_mode', STR, 'torque', 'torque (board current loop, WHEEL_TORQUE) | duty (motor model, WHEEL_DUTY)',
          choices=tuple(CONTROL_MODES)),
    Param('command_timeout_s', FLOAT, 0.1, 'a command older than this (since it arrived, or by its stamp when '
          'it arrived), or stamped this far ahead, gives zero torque and disarms; capped by watchdog_ms', 's', gt=0, le=MAX_COMMAND_TIMEOUT_S,
          dynamic=True),
    Param('telemetry_timeout_s', FLOAT, 0.1, 'no TELEMETRY this long: zero torque, disarmed until telemetry returns and a '
          'fresh command arrives', 's', gt=0,
          le=MAX_TELEMETRY_TIMEOUT_S),
    Param('duty_feedforward_full_nm', FLOAT, 0.05, 'duty mode: the back-EMF feed-forward is full from this requested torque up, '
          'proportional below, none at 0 (at most robot.torque_limit_nm)', 'N·m', gt=0, le=10.0),
    Param('heartbeat_hz', FLOAT, 50.0, 'HEARTBEAT rate, at least two per watchdog period', 'Hz',
          ge=MIN_HEARTBEAT_HZ, le=1000.0),
    Param('watchdog_ms', INT, 200, "the board's watchdog, sent in CONFIGURE", 'ms',
          ge=WATCHDOG_MS_RANGE[0], le=WATCHDOG_MS_RANGE[1]),
    Param('telemetry_hz', INT, 500, 'TELEMETRY rate asked of the board; the link is polled at max(this, 200 Hz)',
          'Hz', ge=TELEMETRY_HZ_RANGE[0], le=TELEMETRY_HZ_RANGE[1]),
)
"""The bridge's own parameters (docs/hw_bridge.md); BridgeConfig checks its fields with them."""
_CONFIG_CHECKS = BRIDGE_PARAMETERS[1:] + (
    replace(by_name(ROBOT_PARAMETERS)['robot.torque_limit_nm'], name='torque_limit_nm'),
    Param('handshake_retry_s', FLOAT, 0.25, 'repeat of an unanswered handshake request', 's', gt=0, le=5.0),
)


def control_mode_from_name(name: str) -> ControlMode:
    """'torque' | 'duty' -> ControlMode."""
    try:
        return CONTROL_MODES[name]
    except (KeyError, TypeError):
        raise ValueError(f'control_mode must be one of {" | ".join(CONTROL_MODES)}, got {name!r}') from None


@dataclass(frozen=True)
class BridgeConfig:
    """What the bridge asks of the board and how it treats commands; validated on construction."""

    control_mode: ControlMode = ControlMode.TORQUE
    command_timeout_s: float = 0.1
    heartbeat_hz: float = 50.0
    watchdog_ms: int = 200
    telemetry_hz: int = 500
    torque_limit_nm: float = 2.5       # robot.torque_limit_nm: larger commands are refused
    handshake_retry_s: float = 0.25
    telemetry_timeout_s: float = 0.1   # no TELEMETRY for this long: arming withdrawn
    duty_feedforward_full_nm: float = 0.05   # duty mode: full back-EMF feed-forward from this torque up
    drive_limits: DriveLimits = field(default_factory=load_drive_limits)   # config/motor.yaml

    def __post_init__(self) -> None:
        object.__setattr__(self, 'control_mode', ControlMode(self.control_mode))
        check_fields(self, _CONFIG_CHECKS)
        if self.duty_feedforward_full_nm > self.torque_limit_nm:
            raise ValueError(f'duty_feedforward_full_nm must be <= the torque limit {self.torque_limit_nm:g} N·m, '
                             f'got {self.duty_feedforward_full_nm:g}')
        if not isinstance(self.drive_limits, DriveLimits):
            raise ValueError(f'drive_limits must be a DriveLimits, got {self.drive_limits!r}')
        if 2 / self.heartbeat_hz > self.watchdog_ms / 1000:
            raise ValueError(f'heartbeat_hz {self.heartbeat_hz:g} gives fewer than two heartbeats per watchdog '
                             f'period of {self.watchdog_ms} ms: one late heartbeat would trip the board')

    @property
    def heartbeat_period_s(self) -> float:
        return 1.0 / self.heartbeat_hz

    @property
    def telemetry_silence_s(self) -> float:
        """Connected but no telemetry for this long: the board is silent (arming withdrawn, ERROR)."""
        return max(self.telemetry_timeout_s, 5.0 / self.telemetry_hz)

    @property
    def effective_command_timeout_s(self) -> float:
        """A command is used for at most this long: `command_timeout_s`, capped by the board's watchdog
        period, so no heartbeat repeats a target the board would have dropped had the host gone silent."""
        return min(self.command_timeout_s, self.watchdog_ms / 1000)


class BoardClock:
    """Maps the board's µs timestamps (u32, wrapping) to the host's steady clock.

    host(t_b) = t_b + offset, where offset estimates (host arrival − board time) for the fastest
    sample: it drops at once to any smaller arrival difference and rises by at most
    `max_drift` × elapsed board time (crystal drift, default 200 ppm). A stamp therefore lags the true
    sample instant by the link's minimum latency (≤ 1 ms on USB), not by each frame's queueing delay.
    Stamps never go backwards. A timestamp that does not advance returns None: the caller decides
    (a step back means the board restarted; `reset()` then starts a new mapping).
    """

    def __init__(self, max_drift: float = 2e-4) -> None:
        self.max_drift = require_number('max_drift', max_drift, gt=0)
        self.reset()

    def reset(self) -> None:
        self._last_us: int | None = None
        self._board_s = 0.0
        self._offset_s: float | None = None
        self._last_host_s = -math.inf
        self.step_s: float | None = None   # board time since the previous sample
        self.delay_s = math.nan            # arrival − mapped stamp of the latest sample (≥ 0)

    def to_host(self, timestamp_us: int, received_s: float) -> float | None:
        """Host time of a board sample received at received_s; None if the timestamp did not advance."""
        if self._last_us is None:
            board_s, self.step_s = 0.0, None
        else:
            step_us = wrapping_delta(timestamp_us, self._last_us)
            if step_us <= 0:
                return None
            self.step_s = step_us / US_PER_S
            board_s = self._board_s + self.step_s
        candidate = received_s - board_s
        if self._offset_s is None:
            offset = candidate
        else:
            offset = min(candidate, self._offset_s + self.max_drift * (board_s - self._board_s))
        self._last_us, self._board_s, self._offset_s = timestamp_us, board_s, offset
        host_s = max(board_s + offset, self._last_host_s)
        self._last_host_s = host_s
        self.delay_s = received_s - host_s
        return host_s


class Phase(enum.Enum):
    """Where the link to the board is in its life."""

    DISCONNECTED = 'disconnected'
    IDENTIFYING = 'identifying'   # PING sent, waiting for HELLO
    CONFIGURING = 'configuring'   # CONFIGURE sent, waiting for its ACK
    READY = 'ready'
    REFUSED = 'refused'           # this board cannot be driven (protocol, capability, configuration)


class WheelSample(NamedTuple):
    """What one TELEMETRY frame gives the ROS side: odometry, twist, wheel joints, with its host time."""

    stamp_s: float                 # host steady-clock time of the sample (BoardClock)
    odometry: OdometryEstimate     # pose from the counts; wheel angles from the counts
    linear_m_s: float              # v and ω from the board's filtered wheel rates
    angular_rad_s: float
    left_rate_rad_s: float
    right_rate_rad_s: float
    left_effort_nm: float          # k_t·G·I from the measured motor currents
    right_effort_nm: float


@dataclass
class BridgeCounters:
    """Everything the core counts, for diagnostics; counters only grow."""

    commands: int = 0              # cmd_wheel_effort messages handed in (used or refused)
    commands_refused: int = 0      # non-finite, beyond the torque limit or stamped too long ago: zero torque
    command_timeouts: int = 0      # a command went stale: zero torque
    commands_sent: int = 0         # WHEEL_TORQUE / WHEEL_DUTY frames sent
    duty_clipped: int = 0          # duty mode: the torque needed more than the bus voltage
    heartbeats: int = 0
    arm_requests: int = 0          # heartbeats arm=1 after a revocation (attempts to arm)
    revocations: int = 0           # arming permits withdrawn (reconnect, restart, board disarmed itself)
    telemetry: int = 0
    telemetry_refused: int = 0     # non-finite values or a timestamp that did not advance
    telemetry_implausible: int = 0   # rate, bus voltage or encoder step beyond the drive's limits: dropped
    telemetry_timeouts: int = 0    # arming withdrawn because the board went silent
    statuses: int = 0
    nacks: int = 0                 # refusals of streamed commands (ACK with a result other than OK)
    board_restarts: int = 0        # unsolicited HELLO or board clock stepping back
    handshakes: int = 0            # completed (ACK OK to CONFIGURE)
    handshake_retries: int = 0
    hellos_ignored: int = 0        # HELLOs answering repeated PINGs once identified (not restarts)


class BridgeCore:
    """The bridge's state machine; drive it with on_connected / on_message / on_command / tick."""

    def __init__(self, config: BridgeConfig, odometry: WheelOdometry, motor: MotorParams,
                 send: Callable[[Message], int | None]) -> None:
        self.config = config
        self.odometry = odometry
        self.motor = motor
        self._send_raw = send
        self.clock = BoardClock()
        self.counters = BridgeCounters()
        self.phase = Phase.DISCONNECTED
        self.refusal = ''                   # why the board is refused (Phase.REFUSED)
        self.last_revocation = 'not connected yet'
        self.last_nack = ''
        self.hello: Hello | None = None
        self.status: Status | None = None
        self.flags = StatusFlag(0)
        self.faults = FaultFlag(0)
        self.estop_latched: bool | None = None  # None until the board has told us
        self.handshake_rtt_s = math.nan         # PING -> HELLO of the last handshake
        self._command: tuple[float, float] | None = None
        self._command_s = -math.inf
        self._stale = True
        self._permit = False        # a command arrived since the last revocation
        self._arm_requested = False  # heartbeat arm=1 sent since the last revocation
        self._armed_seen = False    # ... and the board reported ARMED since
        self._request_s = -math.inf
        self._ping_s = -math.inf
        self._configure_seq: int | None = None
        self._reset_seq: int | None = None
        self._reset_answer: Ack | None = None
        self._next_heartbeat_s = -math.inf
        self.last_telemetry: Telemetry | None = None   # the last one used, since the (re)connect
        self._last_telemetry_s = -math.inf
        self._read_s = -math.inf             # the last tick, which follows a read of the link
        self._window = _Window()
        self._plausible = True               # the last sample was within the drive's limits
        self.last_implausible = ''           # why the last refused sample was refused
        self._implausible_s = -math.inf

    # --- link events --------------------------------------------------------------------------

    @property
    def connected(self) -> bool:
        return self.phase is not Phase.DISCONNECTED

    def on_connected(self, now_s: float) -> None:
        """The port (re)opened: new handshake, no arming until a fresh command, odometry rebaselined."""
        self._revoke('link (re)connected')
        self._forget_board(now_s)
        self._next_heartbeat_s = now_s + self.config.heartbeat_period_s
        self._start_handshake(now_s)

    def on_disconnected(self, now_s: float) -> None:  # same signature as the other events
        """The port is gone: nothing is sent or published until it reopens."""
        self.phase = Phase.DISCONNECTED
        self._revoke('link lost')
        self._reset_seq = None

    def _forget_board(self, now_s: float) -> None:
        """A new connection or a restarted board: new count baseline, new clock mapping, flags unknown."""
        self.odometry.rebaseline()
        self.clock.reset()
        self.last_telemetry = None
        self._last_telemetry_s = self._read_s = now_s   # telemetry silence is counted from here
        self._plausible = True
        self.flags, self.faults = StatusFlag(0), FaultFlag(0)

    def _board_restarted(self, reason: str, now_s: float) -> None:
        self.counters.board_restarts += 1
        self._revoke(reason)
        self._forget_board(now_s)
        self._start_handshake(now_s)   # a booted board has its power-up configuration again

    def _start_handshake(self, now_s: float) -> None:
        self.phase = Phase.IDENTIFYING
        self.refusal = ''
        self._configure_seq = None
        self._send(Heartbeat(arm=False))
        self._send_ping(now_s)
        self._request_s = now_s

    def _send_ping(self, now_s: float) -> None:
        self._send(Ping())
        self._ping_s = now_s

    def _refuse(self, reason: str) -> None:
        self.phase = Phase.REFUSED
        self.refusal = reason
        self._revoke(reason)

    def _revoke(self, reason: str) -> None:
        if self._permit or self._arm_requested:
            self.counters.revocations += 1
        self._permit = self._arm_requested = self._armed_seen = False
        self.last_revocation = reason

    def _send(self, message: Message) -> int | None:
        return self._send_raw(message) if self.connected else None

    # --- commands -----------------------------------------------------------------------------

    def on_command(self, left_nm: float, right_nm: float, now_s: float, stamp_age_s: float | None = None) -> None:
        """A wheel-torque command (N·m, REP-103 signs) received at now_s; stamp_age_s = arrival minus
        its header stamp (None: unstamped). A bad command (also one stamped further from its arrival than
        the command time-out, in the past or in the future) zeroes the target, then raises ValueError."""
        limit = self.config.torque_limit_nm
        problem = ''
        if not (math.isfinite(left_nm) and math.isfinite(right_nm)):
            problem = f'command not finite: ({left_nm!r}, {right_nm!r})'
        elif abs(left_nm) > limit or abs(right_nm) > limit:
            problem = f'command ({left_nm:g}, {right_nm:g}) N·m beyond the torque limit {limit:g} N·m'
        elif stamp_age_s is not None and stamp_age_s > self.config.effective_command_timeout_s:
            problem = (f'command stamped {stamp_age_s:.3f} s before it arrived '
                       f'(command time-out {self.config.effective_command_timeout_s:g} s)')
        elif stamp_age_s is not None and -stamp_age_s > self.config.effective_command_timeout_s:
            problem = (f'command stamped {-stamp_age_s:.3f} s after it arrived: a clock that is not the host\'s '
                       f'(command time-out {self.config.effective_command_timeout_s:g} s)')
        if problem:
            self.refuse_command(now_s)
            raise ValueError(problem)
        if self.connected:
            self._check_timeouts(now_s)   # a silent board is withdrawn before this command could use it
        self.counters.commands += 1
        self._command, self._command_s, self._stale = (float(left_nm), float(right_nm)), now_s, False
        self._window.commands += 1
        if not (self.estop_latched or self.faults or self._board_silent()):
            self._permit = True   # a command during an e-stop, a fault or a silent board grants nothing
        if self._arm_wanted():
            if not self._arm_requested:
                self._send_heartbeat()   # arm first: a command reaching a disarmed board is ignored
            self._send_target(now_s)

    def refuse_command(self, now_s: float) -> None:
        """A command that cannot be used (bad values, a malformed message): zero torque at once.
        It grants no arming permit."""
        self.counters.commands += 1
        self.counters.commands_refused += 1
        self._command, self._stale = None, True
        if self._arm_requested:
            self._send_target(now_s)

    def target_nm(self, now_s: float) -> tuple[float, float]:
        """The wheel torques the board should apply now: the command, or zero once it is stale, while
        arming is withdrawn, or while the last telemetry was implausible."""
        if (self._command is None or now_s - self._command_s > self.config.effective_command_timeout_s
                or not self._permit or not self._plausible):
            return 0.0, 0.0
        return self._command

    def _board_silent(self) -> bool:
        """No telemetry for the silence time up to the last read of the link (the last tick): when the
        host itself stalls, unread frames are not the board's silence (its watchdog covers the host)."""
        return self._read_s - self._last_telemetry_s > self.config.telemetry_silence_s

    def _arm_wanted(self) -> bool:
        return (self.phase is Phase.READY and self._permit and not self.estop_latched
                and not self.faults and not self.flags & StatusFlag.ESTOP_BUTTON)

    def _send_heartbeat(self) -> None:
        arm = self._arm_wanted()
        if arm and not self._arm_requested:
            self.counters.arm_requests += 1
            self._arm_requested = True
        self.counters.heartbeats += 1
        self._send(Heartbeat(arm=arm))

    def _send_target(self, now_s: float) -> None:
        left, right = self.target_nm(now_s)
        if self.config.control_mode is ControlMode.TORQUE:
            message = WheelTorqueCommand(left, right)
        else:
            message = WheelDutyCommand(*self._duties(left, right))
        if self._send(message) is not None:
            self.counters.commands_sent += 1

    def _duties(self, left_nm: float, right_nm: float) -> tuple[float, float]:
        """Duty for each wheel torque at the last measured rate and bus voltage (0 without telemetry).

        Zero torque is duty 0 (the bridge brakes the motor), never the duty that cancels the back-EMF;
        the feed-forward share grows with the request, full from `duty_feedforward_full_nm`, so a
        request near zero is a duty near zero and a wrong k_e or rate cannot keep the wheels driven.
        """
        telemetry = self.last_telemetry
        if telemetry is None:
            return 0.0, 0.0
        full_nm = self.config.duty_feedforward_full_nm
        duties = []
        for torque, rate in ((left_nm, telemetry.left_rate_rad_s), (right_nm, telemetry.right_rate_rad_s)):
            if torque == 0.0:
                duties.append(0.0)
                continue
            command = duty_for_torque(self.motor, torque, rate, telemetry.bus_voltage_v,
                                      back_emf_share=min(1.0, abs(torque) / full_nm))
            self.counters.duty_clipped += command.clipped
            duties.append(command.duty)
        return duties[0], duties[1]

    # --- time ---------------------------------------------------------------------------------

    def tick(self, now_s: float) -> None:
        """Call often (every poll): handshake retries, stale-command zeroing, the heartbeat schedule."""
        if not self.connected:
            return
        self._read_s = now_s
        config = self.config
        if self.phase in (Phase.IDENTIFYING, Phase.CONFIGURING) and now_s - self._request_s >= config.handshake_retry_s:
            self.counters.handshake_retries += 1
            self._request_s = now_s
            if self.phase is Phase.IDENTIFYING:
                self._send_ping(now_s)
            else:
                self._send_configure()
        self._check_timeouts(now_s)
        if now_s >= self._next_heartbeat_s:
            self._send_heartbeat()
            if self._arm_requested:
                self._send_target(now_s)
            self._next_heartbeat_s += config.heartbeat_period_s
            if self._next_heartbeat_s <= now_s:   # we were late: keep the rate, drop the missed beats
                self._next_heartbeat_s = now_s + config.heartbeat_period_s

    def _check_timeouts(self, now_s: float) -> None:
        """A stale command or a silent board withdraws arming (see _withdraw)."""
        timeout_s = self.config.effective_command_timeout_s
        if not self._stale and now_s - self._command_s > timeout_s:
            self._stale = True
            self.counters.command_timeouts += 1
        if self._permit and now_s - self._command_s > timeout_s:   # also after refused commands
            self._withdraw(now_s, f'no usable command for {timeout_s:g} s')
        if self._permit and self._board_silent():
            self.counters.telemetry_timeouts += 1
            self._withdraw(now_s, f'no telemetry for {self._read_s - self._last_telemetry_s:.3f} s')

    def _withdraw(self, now_s: float, reason: str) -> None:
        """Stop driving now: zero target, then a disarming heartbeat; a fresh command arms again."""
        was_armed = self._arm_requested
        self._revoke(reason)
        if was_armed:
            self._send_target(now_s)     # zero at once, not at the next heartbeat
            self._send_heartbeat()       # arm=0: the board disarms now, not a watchdog period later

    # --- what the board sends -----------------------------------------------------------------

    def on_message(self, message: Message, now_s: float, seq: int | None = None) -> WheelSample | None:
        """Handle one message from the board received at now_s (seq: its frame's sequence number);
        a TELEMETRY gives a WheelSample."""
        if isinstance(message, Telemetry):
            return self._on_telemetry(message, now_s)
        if isinstance(message, Status):
            self.counters.statuses += 1
            self.status = message
            self._on_flags(message.flags, message.faults)
        elif isinstance(message, Hello):
            self._on_hello(message, now_s, seq)
        elif isinstance(message, Ack):
            self._on_ack(message, now_s)
        return None

    def _on_hello(self, hello: Hello, now_s: float, seq: int | None) -> None:
        boot = seq == 0   # docs/protocol.md §6.1: the boot HELLO is the board's first frame
        if self.phase is not Phase.IDENTIFYING and not boot:
            # an answer to a repeated PING that arrived after the first answer: not a restart
            self.counters.hellos_ignored += 1
            return
        self.hello = hello
        if self.phase is Phase.IDENTIFYING:
            self.handshake_rtt_s = now_s - self._ping_s
            needed = REQUIRED_CAPABILITY[self.config.control_mode]
            if hello.protocol_version != PROTOCOL_VERSION:
                self._refuse(f'board speaks protocol version {hello.protocol_version}, this bridge {PROTOCOL_VERSION}')
            elif not hello.capabilities & needed:
                self._refuse(f'board lacks {needed.name} (capabilities {hello.capabilities!r}) for '
                             f'control_mode {self.config.control_mode.name.lower()}')
            else:
                self.phase = Phase.CONFIGURING
                self._request_s = now_s
                self._send_configure()
        else:
            self._board_restarted('board restarted (HELLO)', now_s)

    def _send_configure(self) -> None:
        config = self.config
        self._configure_seq = self._send(Configure(config.control_mode, config.watchdog_ms, config.telemetry_hz))

    def _on_ack(self, ack: Ack, now_s: float) -> None:
        if ack.acked_type == Configure.TYPE_ID and self.phase is Phase.CONFIGURING and ack.acked_seq == self._configure_seq:
            if ack.accepted:
                self.phase = Phase.READY
                self.counters.handshakes += 1
            elif ack.result == AckResult.REFUSED_WHILE_ARMED:
                self._send(Heartbeat(arm=False))
                self._request_s = now_s
                self._send_configure()
            else:
                self._refuse(f'board refused CONFIGURE: {ack.result.name}')
        elif ack.acked_type == EStopReset.TYPE_ID and ack.acked_seq == self._reset_seq:
            self._reset_answer = ack
        elif not ack.accepted:
            self.counters.nacks += 1
            self.last_nack = f'type 0x{ack.acked_type:02x} seq {ack.acked_seq}: {ack.result.name}'
            if ack.result == AckResult.WRONG_MODE and self.phase is Phase.READY:
                self._revoke('board in the wrong control mode')
                self._start_handshake(now_s)   # it lost its configuration: configure again

    def _on_flags(self, flags: StatusFlag, faults: FaultFlag) -> None:
        self.flags, self.faults = flags, faults
        self.estop_latched = bool(flags & StatusFlag.ESTOP_LATCHED)
        armed = bool(flags & StatusFlag.ARMED)
        if armed and self._arm_requested:
            self._armed_seen = True
        elif not armed and self._armed_seen:
            if self.estop_latched:
                self._revoke('board e-stop latched')
            elif faults:
                self._revoke(f'board fault {faults!r}')
            elif flags & StatusFlag.WATCHDOG_TRIPPED:
                self._revoke('board watchdog tripped')
            else:
                self._revoke('board disarmed')
        if (self.estop_latched or faults) and self._permit:
            self._revoke('board e-stop latched' if self.estop_latched else f'board fault {faults!r}')

    def _on_telemetry(self, telemetry: Telemetry, now_s: float) -> WheelSample | None:
        counters = self.counters
        counters.telemetry += 1
        self._window.telemetry += 1
        self._on_flags(telemetry.flags, telemetry.faults)
        values = (telemetry.left_rate_rad_s, telemetry.right_rate_rad_s, telemetry.left_current_a,
                  telemetry.right_current_a, telemetry.bus_voltage_v)
        if not all(map(math.isfinite, values)):
            counters.telemetry_refused += 1
            return None
        problem = self.config.drive_limits.problem(telemetry.left_rate_rad_s, telemetry.right_rate_rad_s,
                                                   telemetry.bus_voltage_v)
        if problem:
            self._implausible(problem, now_s)
            return None
        stamp_s = self.clock.to_host(telemetry.timestamp_us, now_s)
        if stamp_s is None:
            previous = self.last_telemetry
            counters.telemetry_refused += 1
            if previous is not None and wrapping_delta(telemetry.timestamp_us, previous.timestamp_us) < 0:
                self._board_restarted('board restarted (clock stepped back)', now_s)   # its HELLO was lost
            return None
        # the baseline sample (step_s None) ignores dt
        dt_s = self.clock.step_s if self.clock.step_s is not None else 1.0 / self.config.telemetry_hz
        try:
            estimate = self.odometry.update(telemetry.left_count, telemetry.right_count, dt_s)
        except ImplausibleStep as error:
            self._implausible(str(error), now_s)
            return None
        self._window.add_delay(self.clock.delay_s)
        self.last_telemetry, self._last_telemetry_s = telemetry, now_s
        was_plausible, self._plausible = self._plausible, True
        if self._arm_requested and (self.config.control_mode is ControlMode.DUTY or not was_plausible):
            self._send_target(now_s)   # the duty for a torque depends on the wheel rate: follow each measurement
        left_rate, right_rate = telemetry.left_rate_rad_s, telemetry.right_rate_rad_s
        linear, angular = self.odometry.twist_from_wheel_rates(left_rate, right_rate)
        return WheelSample(stamp_s, estimate, linear, angular, left_rate, right_rate,
                           wheel_torque_from_current_nm(self.motor, telemetry.left_current_a),
                           wheel_torque_from_current_nm(self.motor, telemetry.right_current_a))

    def _implausible(self, problem: str, now_s: float) -> None:
        """A sample outside the drive's physical limits: dropped, counted, ERROR, zero torque at once."""
        self.counters.telemetry_implausible += 1
        self.last_implausible, self._implausible_s = problem, now_s
        was_plausible, self._plausible = self._plausible, False
        if was_plausible and self._arm_requested:
            self._send_target(now_s)

    # --- e-stop reset -------------------------------------------------------------------------

    def request_estop_reset(self) -> int | None:
        """Send ESTOP_RESET; its seq (to match the ACK), or None when the link is down."""
        self._reset_answer = None
        self._reset_seq = self._send(EStopReset())
        return self._reset_seq

    def estop_reset_answer(self) -> Ack | None:
        """The board's ACK to the last ESTOP_RESET, once it has arrived."""
        return self._reset_answer

    # --- diagnostics --------------------------------------------------------------------------

    def health(self, now_s: float) -> tuple[Level, str]:
        """The bridge's condition in one level and sentence."""
        if self.phase is Phase.DISCONNECTED:
            return Level.ERROR, 'link to the board is down'
        if self.phase is Phase.REFUSED:
            return Level.ERROR, self.refusal
        if now_s - self._last_telemetry_s > self.config.telemetry_silence_s:
            return Level.ERROR, f'no telemetry for {now_s - self._last_telemetry_s:.2f} s'
        if self.faults:
            return Level.ERROR, f'board fault {self.faults!r}'
        if not self._plausible or now_s - self._implausible_s < IMPLAUSIBLE_REPORT_S:
            return Level.ERROR, f'implausible telemetry refused (zero torque): {self.last_implausible}'
        if self.phase is not Phase.READY:
            return Level.WARN, f'handshake: {self.phase.value}'
        if self.estop_latched:
            return Level.WARN, 'e-stop latched (service reset_estop clears it)'
        if self.flags & StatusFlag.ARMED:
            return Level.OK, 'armed' + (', command stale: zero torque' if self._stale else '')
        if self.flags & StatusFlag.WATCHDOG_TRIPPED:
            return Level.WARN, 'board watchdog tripped; arms again on the next command'
        return Level.OK, 'ready, disarmed until a command arrives'

    def diagnostic_values(self, now_s: float) -> dict[str, object]:
        """Counters and state for the diagnostics message; starts a new rate/latency window."""
        values: dict[str, object] = {'phase': self.phase.value, 'control_mode': self.config.control_mode.name.lower(),
                                     'arm_permit': self._permit, 'arm_requested': self._arm_requested,
                                     'board_flags': repr(self.flags), 'board_faults': repr(self.faults),
                                     'estop_latched': self.estop_latched, 'last_revocation': self.last_revocation,
                                     'last_nack': self.last_nack, 'last_implausible': self.last_implausible,
                                     'handshake_rtt_ms': f'{self.handshake_rtt_s * 1e3:.3f}'}
        values.update(self._window.take(now_s))
        values.update(vars(self.counters))
        if self.hello is not None:
            values.update(board_id=f'0x{self.hello.board_id:08x}', board_protocol=self.hello.protocol_version,
                          board_firmware='.'.join(map(str, self.hello.firmware_version)),
                          board_capabilities=repr(self.hello.capabilities))
        if self.status is not None:
            status = self.status
            values.update({f'board_{name}': getattr(status, name) for name in (
                'watchdog_ms', 'telemetry_hz', 'rx_frames', 'rx_crc_errors', 'rx_framing_errors',
                'rx_sequence_gaps', 'rx_unknown_types', 'rx_rejected', 'watchdog_trips')})
        return values


class _Window:
    """Telemetry and command rates and timestamp delays since the last diagnostics message."""

    def __init__(self) -> None:
        self.restart(None)

    def restart(self, now_s: float | None) -> None:
        self.start_s = now_s
        self.telemetry = self.commands = self.delays = 0
        self.delay_sum_s = self.delay_max_s = 0.0

    def add_delay(self, delay_s: float) -> None:
        self.delay_sum_s += delay_s
        self.delay_max_s = max(self.delay_max_s, delay_s)
        self.delays += 1

    def take(self, now_s: float) -> dict[str, str]:
        elapsed = now_s - self.start_s if self.start_s is not None else 0.0
        mean = self.delay_sum_s / self.delays if self.delays else 0.0
        values = {'telemetry_rate_hz': f'{self.telemetry / elapsed if elapsed > 0 else 0.0:.1f}',
                  'command_rate_hz': f'{self.commands / elapsed if elapsed > 0 else 0.0:.1f}',
                  'telemetry_delay_mean_ms': f'{mean * 1e3:.3f}',
                  'telemetry_delay_max_ms': f'{self.delay_max_s * 1e3:.3f}'}
        self.restart(now_s)
        return values
