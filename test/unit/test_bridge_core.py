"""bridge_core with injected time and a recording link: handshake, arming policy, heartbeat schedule,
stale commands, telemetry -> odometry values, link loss, board restarts, duty mode, the board clock."""
from __future__ import annotations

import math

import pytest

from wmr_control.model import load_robot_params
from wmr_hw_bridge.bridge_core import (
    BoardClock,
    BridgeConfig,
    BridgeCore,
    Level,
    Phase,
    control_mode_from_name,
)
from wmr_hw_bridge.messages import (
    Ack,
    AckResult,
    Capability,
    Configure,
    ControlMode,
    EStopReset,
    FaultFlag,
    Heartbeat,
    Hello,
    Ping,
    StatusFlag,
    Telemetry,
    WheelDutyCommand,
    WheelTorqueCommand,
)
from wmr_hw_bridge.motor_model import MotorParams, duty_for_torque
from wmr_hw_bridge.wheel_odometry import WheelOdometry

ROBOT = load_robot_params()
MOTOR = MotorParams(resistance_ohm=0.9, torque_constant_nm_per_a=0.035, back_emf_v_s_per_rad=0.035, gear_ratio=30)
HELLO = Hello(1, (0, 1, 0), 0x1234ABCD, Capability.TORQUE_MODE | Capability.DUTY_MODE)
ARMED = StatusFlag.ARMED
TICK_RAD = 2 * math.pi / ROBOT.encoder_ticks_per_rev


class RecordingLink:
    """Stands in for LinkManager.send: numbers and keeps every frame the core sends."""

    def __init__(self) -> None:
        self.history = []   # (message, seq)
        self._taken = 0

    def send(self, message):
        self.history.append((message, len(self.history)))
        return len(self.history) - 1

    def take(self) -> list:
        """The messages sent since the last take."""
        new = [message for message, _ in self.history[self._taken:]]
        self._taken = len(self.history)
        return new

    def count(self, message_type) -> int:
        return sum(isinstance(message, message_type) for message, _ in self.history)

    def seq_of(self, message_type) -> int:
        """seq of the last frame of this type."""
        return max(seq for message, seq in self.history if isinstance(message, message_type))


class Harness:
    """A core with a recording link and a board-side telemetry factory, on one injected clock."""

    def __init__(self, **config) -> None:
        self.link = RecordingLink()
        self.config = BridgeConfig(**{'torque_limit_nm': ROBOT.torque_limit_nm, **config})
        self.core = BridgeCore(self.config, WheelOdometry.from_robot_params(ROBOT), MOTOR, self.link.send)
        self.t = 10.0
        self.board_us = 5_000_000
        self.counts = [0, 0]

    def at(self, t: float) -> Harness:
        self.t = t
        return self

    def ready(self) -> Harness:
        """Connect and complete the handshake."""
        core = self.core
        core.on_connected(self.t)
        core.on_message(HELLO, self.t + 0.001, seq=1)
        core.on_message(Ack(self.link.seq_of(Configure), Configure.TYPE_ID, AckResult.OK), self.t + 0.002)
        assert core.phase is Phase.READY
        self.t += 0.002
        self.link.take()
        return self

    def telemetry(self, flags=StatusFlag(0), faults=FaultFlag(0), dt_s=0.002, rates=(0.0, 0.0),
                  currents=(0.0, 0.0), bus_v=24.0, ticks=(0, 0), delay_s=0.0005):
        """The board's next TELEMETRY (dt_s after the previous), received delay_s after it was taken."""
        self.board_us += round(dt_s * 1e6)
        self.t += dt_s
        self.counts = [c + d for c, d in zip(self.counts, ticks)]
        message = Telemetry(self.board_us % (1 << 32), self.counts[0], self.counts[1], rates[0], rates[1],
                            currents[0], currents[1], bus_v, flags, faults)
        return self.core.on_message(message, self.t + delay_s)

    def run(self, until_s: float, flags=StatusFlag(0)) -> list:
        """TELEMETRY (with flags) and a tick every 2 ms, a board that keeps talking, until until_s;
        the messages sent meanwhile."""
        sent = []
        while self.t < until_s:
            self.telemetry(flags)
            self.core.tick(self.t)
            sent += self.link.take()
        return sent

    def heartbeats(self, until_s: float, step_s: float = 0.001) -> list:
        """Tick every step_s until until_s; the heartbeats sent."""
        while self.t < until_s:
            self.t = round(self.t + step_s, 9)
            self.core.tick(self.t)
        return [m for m in self.link.take() if isinstance(m, Heartbeat)]


# --- configuration ---------------------------------------------------------------------------

@pytest.mark.parametrize('changes, reason', [
    ({'heartbeat_hz': 10.0}, 'heartbeat_hz must be >= 20'),
    ({'heartbeat_hz': 20.0, 'watchdog_ms': 50}, 'fewer than two heartbeats per watchdog'),
    ({'watchdog_ms': 5}, r'watchdog_ms must be an integer in \[10, 1000\]'),
    ({'telemetry_hz': 500.0}, 'telemetry_hz must be an integer'),
    ({'command_timeout_s': 0.0}, 'command_timeout_s must be > 0'),
    ({'command_timeout_s': math.nan}, 'command_timeout_s must be'),
    ({'command_timeout_s': 1e9}, r'command_timeout_s must be > 0 and <= 0\.5'),   # issue 10.3: an upper bound
    ({'command_timeout_s': [0.1]}, 'command_timeout_s must be a number'),        # issue 10.4: no TypeError
])
def test_bad_configuration_is_refused_with_the_reason(changes, reason):
    with pytest.raises(ValueError, match=reason):
        BridgeConfig(**changes)


def test_control_mode_names():
    assert control_mode_from_name('torque') is ControlMode.TORQUE
    assert control_mode_from_name('duty') is ControlMode.DUTY
    with pytest.raises(ValueError, match='control_mode must be one of torque | duty'):
        control_mode_from_name('current')


# --- handshake -------------------------------------------------------------------------------

def test_connect_disarms_pings_then_configures_and_is_ready_on_the_ack():
    h = Harness(control_mode=ControlMode.DUTY, watchdog_ms=100, telemetry_hz=1000)
    h.core.on_connected(1.0)
    assert h.link.take() == [Heartbeat(arm=False), Ping()]
    assert h.core.phase is Phase.IDENTIFYING
    h.core.on_message(HELLO, 1.004)
    assert h.core.handshake_rtt_s == pytest.approx(0.004)
    assert h.link.take() == [Configure(ControlMode.DUTY, 100, 1000)]
    h.core.on_message(Ack(h.link.seq_of(Configure) + 7, Configure.TYPE_ID, AckResult.OK), 1.005)
    assert h.core.phase is Phase.CONFIGURING     # an ACK to another frame does not complete it
    h.core.on_message(Ack(h.link.seq_of(Configure), Configure.TYPE_ID, AckResult.OK), 1.006)
    assert h.core.phase is Phase.READY and h.core.counters.handshakes == 1


def test_unanswered_requests_are_repeated():
    h = Harness(handshake_retry_s=0.25)
    h.core.on_connected(1.0)
    h.at(1.0).heartbeats(1.6)
    assert h.link.count(Ping) == 3   # at 1.0, 1.25, 1.5
    h.core.on_message(HELLO, 1.6)
    h.at(1.6).heartbeats(1.86)
    assert h.link.count(Configure) == 2 and h.core.counters.handshake_retries == 3


@pytest.mark.parametrize('hello, reason', [
    (Hello(2, (1, 0, 0), 1, Capability.TORQUE_MODE), 'protocol version 2'),
    (Hello(1, (0, 1, 0), 1, Capability.DUTY_MODE), 'lacks TORQUE_MODE'),
])
def test_a_board_it_cannot_drive_is_refused_and_never_armed(hello, reason):
    h = Harness()
    h.core.on_connected(1.0)
    h.core.on_message(hello, 1.001)
    assert h.core.phase is Phase.REFUSED and reason in h.core.refusal
    h.link.take()
    h.core.on_command(1.0, 1.0, 1.01)
    beats = h.at(1.01).heartbeats(1.5)
    assert beats and not any(b.arm for b in beats)
    assert not [m for m in h.link.history if isinstance(m[0], (Configure, WheelTorqueCommand))]
    assert h.core.health(1.5) == (Level.ERROR, h.core.refusal)


def test_configure_refused_while_armed_disarms_and_retries_other_refusals_are_final():
    h = Harness()
    h.core.on_connected(1.0)
    h.core.on_message(HELLO, 1.001)
    h.link.take()
    h.core.on_message(Ack(h.link.seq_of(Configure), Configure.TYPE_ID, AckResult.REFUSED_WHILE_ARMED), 1.002)
    assert h.link.take() == [Heartbeat(arm=False), Configure(ControlMode.TORQUE, 200, 500)]
    assert h.core.phase is Phase.CONFIGURING
    h.core.on_message(Ack(h.link.seq_of(Configure), Configure.TYPE_ID, AckResult.UNSUPPORTED_MODE), 1.003)
    assert h.core.phase is Phase.REFUSED and 'UNSUPPORTED_MODE' in h.core.refusal


# --- arming ----------------------------------------------------------------------------------

def test_no_arming_before_a_command_then_heartbeat_arms_before_the_first_torque():
    h = Harness().ready()
    beats = [m for m in h.run(h.t + 0.5) if isinstance(m, Heartbeat)]
    assert len(beats) in (24, 25, 26) and not any(b.arm for b in beats)
    h.core.on_command(1.25, -0.5, h.t)
    assert h.link.take() == [Heartbeat(arm=True), WheelTorqueCommand(1.25, -0.5)]
    h.core.on_command(0.75, 0.5, h.t + 0.005)
    assert h.link.take() == [WheelTorqueCommand(0.75, 0.5)]   # armed: commands go out at once, alone
    h.core.tick(h.t + 0.03)
    assert h.link.take() == [Heartbeat(arm=True), WheelTorqueCommand(0.75, 0.5)]   # each beat carries the target


def test_after_a_reconnect_only_a_fresh_command_arms_again():
    h = Harness(command_timeout_s=0.1).ready()
    h.core.on_command(1.0, 1.0, h.t)
    h.telemetry(ARMED)
    h.core.on_disconnected(h.t)
    assert h.core.health(h.t) == (Level.ERROR, 'link to the board is down')
    h.link.take()
    h.heartbeats(h.t + 0.01)
    assert h.link.take() == []   # nothing is sent while down
    h.ready()                    # back within 15 ms: the old command is not even stale yet
    beats = h.heartbeats(h.t + 0.06)
    assert beats and not any(b.arm for b in beats)
    assert h.core.last_revocation == 'link (re)connected'
    h.core.on_command(0.5, 0.5, h.t)
    assert h.link.take() == [Heartbeat(arm=True), WheelTorqueCommand(0.5, 0.5)]


def test_the_board_disarming_itself_withdraws_arming_until_the_next_command():
    h = Harness().ready()
    h.core.on_command(1.0, 1.0, h.t)
    h.link.take()
    h.telemetry()                          # sampled before the heartbeat arrived: not a disarm
    assert h.core.diagnostic_values(h.t)['arm_permit'] is True
    h.telemetry(ARMED)
    h.telemetry(StatusFlag.WATCHDOG_TRIPPED)   # the board's watchdog fired (e.g. a host stall)
    assert h.core.last_revocation == 'board watchdog tripped'
    assert h.core.health(h.t) == (Level.WARN, 'board watchdog tripped; arms again on the next command')
    beats = [m for m in h.run(h.t + 0.2, StatusFlag.WATCHDOG_TRIPPED) if isinstance(m, Heartbeat)]
    assert beats and not any(b.arm for b in beats)
    h.core.on_command(0.2, 0.2, h.t)
    assert h.link.take() == [Heartbeat(arm=True), WheelTorqueCommand(0.2, 0.2)]


def test_estop_latch_blocks_arming_and_only_a_command_after_the_reset_arms():
    h = Harness().ready()
    h.core.on_command(1.0, 1.0, h.t)
    h.telemetry(ARMED)
    assert h.core.estop_latched is False
    h.telemetry(StatusFlag.ESTOP_LATCHED | StatusFlag.ESTOP_BUTTON)
    assert h.core.estop_latched is True
    assert h.core.health(h.t) == (Level.WARN, 'e-stop latched (service reset_estop clears it)')
    h.link.take()
    h.core.on_command(0.5, 0.5, h.t)        # commands during the latch grant nothing
    h.telemetry(StatusFlag.ESTOP_LATCHED)
    assert not any(b.arm for b in h.heartbeats(h.t + 0.1))
    seq = h.core.request_estop_reset()
    assert h.link.take() == [EStopReset()] and h.core.estop_reset_answer() is None
    h.core.on_message(Ack(seq, EStopReset.TYPE_ID, AckResult.OK), h.t)
    assert h.core.estop_reset_answer() == Ack(seq, EStopReset.TYPE_ID, AckResult.OK)
    h.telemetry()
    assert h.core.estop_latched is False
    assert not any(b.arm for b in h.heartbeats(h.t + 0.1))
    h.core.on_command(0.5, 0.5, h.t)
    assert h.link.take()[0] == Heartbeat(arm=True)


def test_a_fault_withdraws_arming_and_is_an_error():
    h = Harness().ready()
    h.core.on_command(1.0, 1.0, h.t)
    h.telemetry(ARMED)
    h.telemetry(StatusFlag(0), FaultFlag.DRIVER_LEFT)
    assert h.core.health(h.t)[0] is Level.ERROR and 'DRIVER_LEFT' in h.core.health(h.t)[1]
    h.link.take()
    h.core.on_command(1.0, 1.0, h.t)
    assert not any(isinstance(m, Heartbeat) and m.arm for m in h.link.take())


# --- commands and the heartbeat schedule --------------------------------------------------------

def test_a_stale_command_becomes_zero_torque_at_once_then_the_board_is_disarmed():
    h = Harness(command_timeout_s=0.1).ready()
    start = h.t
    h.core.on_command(1.5, 1.0, start)
    h.telemetry(ARMED)
    h.link.take()
    h.at(start).heartbeats(start + 0.1)
    assert h.core.target_nm(start + 0.1) == (1.5, 1.0)
    h.core.tick(start + 0.1011)
    assert h.link.take() == [WheelTorqueCommand(0.0, 0.0), Heartbeat(arm=False)]
    assert h.core.counters.command_timeouts == 1 and 'no usable command' in h.core.last_revocation
    before = len(h.link.history)
    beats = h.at(start + 0.1011).heartbeats(start + 0.3)
    assert len(beats) >= 9 and not any(b.arm for b in beats)                  # disarmed, nothing else sent
    assert len(h.link.history) - before == len(beats)


@pytest.mark.parametrize('left, right, age, reason', [
    (math.nan, 0.0, None, 'not finite'),
    (0.0, math.inf, None, 'not finite'),
    (2.6, 0.0, None, 'beyond the torque limit 2.5'),
    (1.0, 1.0, 0.5, 'stamped 0.500 s before it arrived'),
    (1.0, 1.0, -3600.0, 'stamped 3600.000 s after it arrived'),   # was taken as fresh (2026-12-18)
    (1.0, 1.0, -0.101, 'stamped 0.101 s after it arrived'),
])
def test_bad_commands_zero_the_torque_and_raise(left, right, age, reason):
    h = Harness().ready()
    h.core.on_command(1.0, 1.0, h.t)
    h.link.take()
    with pytest.raises(ValueError, match=reason):
        h.core.on_command(left, right, h.t + 0.001, age)
    assert h.link.take() == [WheelTorqueCommand(0.0, 0.0)]
    assert h.core.target_nm(h.t + 0.002) == (0.0, 0.0) and h.core.counters.commands_refused == 1


def test_a_refused_command_grants_no_arming():
    h = Harness().ready()
    with pytest.raises(ValueError):
        h.core.on_command(math.nan, 0.0, h.t)
    assert not any(b.arm for b in h.heartbeats(h.t + 0.2))


def test_heartbeats_keep_a_fixed_rate_and_a_late_tick_does_not_burst():
    h = Harness(heartbeat_hz=50.0).ready()
    start = h.t
    beats = h.heartbeats(start + 1.0, step_s=0.0005)
    assert len(beats) in (49, 50, 51)
    h.core.tick(start + 1.3)                    # the executor was 300 ms late
    assert len([m for m in h.link.take() if isinstance(m, Heartbeat)]) == 1
    assert len(h.at(start + 1.3).heartbeats(start + 1.5, step_s=0.001)) == 10


# --- telemetry -------------------------------------------------------------------------------

def test_telemetry_gives_odometry_wheel_joints_twist_and_measured_effort():
    h = Harness().ready()
    assert h.telemetry().odometry.x_m == 0.0           # the first sample is the baseline
    sample = h.telemetry(ARMED, rates=(6.0, 7.0), currents=(1.5, -0.5), ticks=(1200, 1200))
    assert sample.odometry.left_wheel_rad == pytest.approx(2 * math.pi, rel=1e-15)
    assert sample.odometry.x_m == pytest.approx(2 * math.pi * ROBOT.wheel_radius_m, rel=1e-15)
    assert sample.odometry.y_m == 0.0 and sample.odometry.yaw_rad == 0.0
    r, track = ROBOT.wheel_radius_m, ROBOT.track_width_m
    assert sample.linear_m_s == pytest.approx(r * 6.5) and sample.angular_rad_s == pytest.approx(r * 1.0 / track)
    k = MOTOR.torque_constant_nm_per_a * MOTOR.gear_ratio
    assert (sample.left_effort_nm, sample.right_effort_nm) == pytest.approx((1.5 * k, -0.5 * k))
    assert (sample.left_rate_rad_s, sample.right_rate_rad_s) == (6.0, 7.0)


def test_counts_wrapping_at_the_int32_limit_are_motion_not_a_jump():
    h = Harness().ready()
    h.counts = [2**31 - 100, 2**31 - 100]
    h.telemetry()
    h.counts = [-(2**31) + 500, -(2**31) + 500]   # 600 ticks later, across the wrap
    sample = h.telemetry()
    assert sample.odometry.x_m == pytest.approx(math.pi * ROBOT.wheel_radius_m, rel=1e-12)   # half a turn
    assert sample.odometry.left_wheel_rad == pytest.approx(math.pi, rel=1e-12)


def test_after_link_loss_odometry_resumes_from_a_new_baseline_without_extrapolating():
    h = Harness().ready()
    h.telemetry()
    moving = h.telemetry(ticks=(600, 600), rates=(30.0, 30.0))
    h.core.on_disconnected(h.t)
    h.ready()
    # the board kept counting while the link was down; the first sample after is only a baseline
    after = h.telemetry(ticks=(50_000, 50_000))
    assert (after.odometry.x_m, after.odometry.y_m) == (moving.odometry.x_m, moving.odometry.y_m)
    later = h.telemetry(ticks=(1200, 1200))
    assert later.odometry.x_m == pytest.approx(moving.odometry.x_m + 2 * math.pi * ROBOT.wheel_radius_m)


def test_silent_telemetry_is_an_error_and_bad_values_are_refused():
    h = Harness(telemetry_hz=500).ready()
    h.telemetry()
    assert h.core.health(h.t)[0] is Level.OK
    assert h.core.health(h.t + 0.2) == (Level.ERROR, 'no telemetry for 0.20 s')
    accepted_us = h.board_us
    assert h.telemetry(rates=(math.nan, 0.0)) is None
    assert h.telemetry(bus_v=math.inf) is None
    h.board_us = accepted_us   # the same timestamp again
    assert h.telemetry(dt_s=0.0) is None
    assert h.core.counters.telemetry_refused == 3 and h.core.counters.board_restarts == 0


def test_unsolicited_hello_or_a_clock_step_back_is_a_board_restart():
    h = Harness().ready()
    h.core.on_command(1.0, 1.0, h.t)
    h.telemetry(ARMED)
    h.link.take()
    h.core.on_message(HELLO, h.t, seq=0)
    assert h.link.take() == [Heartbeat(arm=False), Ping()] and h.core.phase is Phase.IDENTIFYING
    assert h.core.counters.board_restarts == 1 and h.core.last_revocation == 'board restarted (HELLO)'
    h2 = Harness().ready()
    h2.telemetry()
    h2.board_us -= 3_000_000   # the board's clock restarted; its HELLO was lost
    assert h2.telemetry() is None
    assert h2.core.counters.board_restarts == 1 and h2.core.phase is Phase.IDENTIFYING
    assert h2.telemetry() is not None   # a new mapping from the next sample


def test_a_wrong_mode_nack_reconfigures_other_nacks_are_counted():
    h = Harness().ready()
    h.core.on_message(Ack(3, WheelTorqueCommand.TYPE_ID, AckResult.BAD_VALUE), h.t)
    assert h.core.counters.nacks == 1 and 'BAD_VALUE' in h.core.last_nack and h.core.phase is Phase.READY
    h.core.on_message(Ack(4, WheelTorqueCommand.TYPE_ID, AckResult.WRONG_MODE), h.t)
    assert h.core.phase is Phase.IDENTIFYING and h.link.take() == [Heartbeat(arm=False), Ping()]


# --- duty mode -------------------------------------------------------------------------------

def test_duty_mode_converts_torque_with_the_motor_model_at_the_measured_rate():
    h = Harness(control_mode=ControlMode.DUTY).ready()
    h.core.on_command(1.0, 1.0, h.t)
    assert h.link.take() == [Heartbeat(arm=True), WheelDutyCommand(0.0, 0.0)]   # no measurement yet
    h.telemetry(ARMED, rates=(12.5, 5.0), bus_v=24.0)   # each measurement updates the duty
    assert h.link.take() == [WheelDutyCommand(duty_for_torque(MOTOR, 1.0, 12.5, 24.0).duty,
                                              duty_for_torque(MOTOR, 1.0, 5.0, 24.0).duty)]
    h.core.on_command(1.0, -2.5, h.t)
    expected = (duty_for_torque(MOTOR, 1.0, 12.5, 24.0).duty, duty_for_torque(MOTOR, -2.5, 5.0, 24.0).duty)
    assert h.link.take() == [WheelDutyCommand(*expected)]
    assert round(expected[0], 4) == 0.5826                  # docs/protocol.md §7.1 worked value
    h.core.on_command(2.5, 0.0, h.t)
    h.telemetry(ARMED, rates=(21.0, 0.0), bus_v=24.0)
    h.core.on_command(2.5, 0.0, h.t)
    assert h.link.take()[-1].left == 1.0 and h.core.counters.duty_clipped >= 1
    h.core.tick(h.t + 0.2)   # stale: zero torque is duty 0 (the motor brakes), not a coasting duty
    assert [m for m in h.link.take() if isinstance(m, WheelDutyCommand)][0] == WheelDutyCommand(0.0, 0.0)


def test_diagnostic_values_hold_every_counter_and_window_rates():
    h = Harness().ready()
    h.core.diagnostic_values(h.t)
    for _ in range(100):
        h.telemetry(delay_s=0.001)
    values = h.core.diagnostic_values(h.t + 0.001)
    assert float(values['telemetry_rate_hz']) == pytest.approx(500, rel=0.02)
    assert float(values['telemetry_delay_max_ms']) == pytest.approx(0.0, abs=1e-6)   # constant delay: none beyond the minimum
    assert values['telemetry'] == 100 and values['phase'] == 'ready' and values['board_id'] == '0x1234abcd'
    for name in ('commands', 'commands_refused', 'command_timeouts', 'heartbeats', 'revocations', 'nacks', 'board_restarts'):
        assert name in values


# --- the board clock -------------------------------------------------------------------------

def test_board_clock_takes_the_fastest_sample_and_never_steps_back():
    clock = BoardClock()
    delays = [0.001, 0.003, 0.0005, 0.002, 0.0005]
    stamps = [clock.to_host(1000 * k, 100.0 + 0.001 * k + d) for k, d in enumerate(delays)]
    # host = board + the smallest (arrival - board) seen: the true instant + 0.5 ms once that sample came
    assert stamps[2] == pytest.approx(100.0 + 0.002 + 0.0005, abs=1e-12)
    assert stamps[4] == pytest.approx(100.0 + 0.004 + 0.0005, abs=1e-12)
    assert stamps[3] == pytest.approx(100.0 + 0.003 + 0.0005 + 2e-4 * 0.001, abs=1e-12)   # drift allowance
    assert clock.delay_s == pytest.approx(0.0, abs=1e-12)
    assert clock.to_host(4000, 200.0) is None   # not after the previous sample
    late_first = BoardClock()
    stamps = [late_first.to_host(1000 * k, 100.0 + 0.001 * k + d) for k, d in enumerate([0.004, 0.0005, 0.0005])]
    assert stamps == sorted(stamps) and stamps[1] == stamps[0]   # held until the mapping catches up


def test_board_clock_unwraps_the_u32_timestamp():
    clock = BoardClock()
    start = (1 << 32) - 1500
    first = clock.to_host(start, 50.0)
    second = clock.to_host((start + 2000) % (1 << 32), 50.002)
    assert second - first == pytest.approx(0.002, abs=1e-12) and clock.step_s == pytest.approx(0.002)


def test_board_clock_follows_crystal_drift_within_its_allowance():
    clock = BoardClock(max_drift=2e-4)
    drift = 1e-4   # the board's crystal is slow by 100 ppm: host - board grows
    error = 0.0
    for k in range(0, 200_000, 10):   # 200 s at 100 Hz
        board_s = k * 0.001
        true_host = 10.0 + board_s * (1 + drift)
        stamp = clock.to_host(k * 1000, true_host + 0.0002 + 0.0003 * (k % 7 == 0))
        error = stamp - true_host
    assert 0.0 <= error < 0.001   # still within a millisecond after 20 ms of accumulated drift


# --- safety (issue 10) -------------------------------------------------------------------------

def _pair(message):
    """(left, right) of a torque or duty command, else None."""
    if isinstance(message, WheelTorqueCommand):
        return message.left_nm, message.right_nm
    if isinstance(message, WheelDutyCommand):
        return message.left, message.right
    return None


def _duties(messages) -> list:
    return [(m.left, m.right) for m in messages if isinstance(m, WheelDutyCommand)]


def test_duty_mode_zero_torque_is_duty_zero_whatever_the_rate():
    h = Harness(control_mode=ControlMode.DUTY).ready()
    h.core.on_command(1.0, 1.0, h.t)
    h.telemetry(ARMED, rates=(21.0, 21.0))
    h.link.take()
    h.core.on_command(0.0, 0.0, h.t)              # the controller's stop: brake, never cancel the back-EMF
    assert _duties(h.link.take()) == [(0.0, 0.0)]
    h.telemetry(ARMED, rates=(21.0, 21.0))        # each measurement re-sends the duty: still 0
    assert _duties(h.link.take()) == [(0.0, 0.0)]
    h.core.on_command(1.0, 0.0, h.t)
    h.core.tick(h.t + 0.2)                        # stale: duty 0, not the coasting duty
    assert _duties(h.link.take())[-1] == (0.0, 0.0)


def test_duty_mode_feed_forward_is_bounded_by_the_requested_torque():
    h = Harness(control_mode=ControlMode.DUTY, duty_feedforward_full_nm=0.05).ready()
    h.core.on_command(1.0, 1.0, h.t)
    h.telemetry(ARMED, rates=(21.0, 21.0))
    h.link.take()
    h.core.on_command(1e-9, -0.025, h.t)   # a "zero" of rounding noise, half the feed-forward torque
    (left, right), = _duties(h.link.take())
    assert abs(left) < 1e-6
    assert right == pytest.approx(duty_for_torque(MOTOR, -0.025, 21.0, 24.0, back_emf_share=0.5).duty)
    assert right < duty_for_torque(MOTOR, -0.025, 21.0, 24.0).duty
    h.core.on_command(0.05, 1.0, h.t)      # from duty_feedforward_full_nm up: the full model
    assert _duties(h.link.take()) == [(duty_for_torque(MOTOR, 0.05, 21.0, 24.0).duty,
                                       duty_for_torque(MOTOR, 1.0, 21.0, 24.0).duty)]


@pytest.mark.parametrize('rates, bus_v, reason', [
    ((60.0, 0.0), 24.0, 'left wheel rate 60 rad/s beyond 40 rad/s'),
    ((0.0, -3e38), 24.0, 'right wheel rate'),
    ((0.0, 0.0), 1e-30, 'bus voltage 1e-30 V outside [18, 30] V'),
    ((0.0, 0.0), 80.0, 'bus voltage 80 V outside'),
])
def test_implausible_rates_or_bus_voltage_are_refused_with_zero_torque(rates, bus_v, reason):
    for mode in (ControlMode.DUTY, ControlMode.TORQUE):
        h = Harness(control_mode=mode).ready()
        h.core.on_command(0.5, 0.5, h.t)
        h.telemetry(ARMED, rates=(5.0, 5.0))
        h.link.take()
        assert h.telemetry(ARMED, rates=rates, bus_v=bus_v) is None           # dropped: nothing published
        assert h.core.counters.telemetry_implausible == 1
        level, message = h.core.health(h.t)
        assert level is Level.ERROR and reason in message
        sent = [m for m in h.link.take() if isinstance(m, (WheelDutyCommand, WheelTorqueCommand))]
        assert sent and all(_pair(m) == (0.0, 0.0) for m in sent)
        h.core.on_command(0.5, 0.5, h.t)                                     # zero until a plausible sample
        assert all(_pair(m) == (0.0, 0.0) for m in h.link.take() if _pair(m) is not None)
        assert h.telemetry(ARMED, rates=(5.0, 5.0)) is not None
        h.core.on_command(0.5, 0.5, h.t)
        assert [_pair(m) for m in h.link.take() if _pair(m) is not None][-1][0] != 0.0


def test_no_heartbeat_carries_a_target_older_than_the_watchdog_period():
    h = Harness(command_timeout_s=0.5, watchdog_ms=200).ready()   # a time-out longer than the watchdog
    start = h.t
    h.core.on_command(1.0, 1.0, start)
    h.telemetry(ARMED)
    h.link.take()
    sent = []
    while h.t < start + 0.45:
        h.telemetry(ARMED)   # the board keeps talking; only the command source is silent
        h.core.tick(h.t)
        sent += [(h.t, m) for m in h.link.take()]
    targets = [(t, m) for t, m in sent if isinstance(m, WheelTorqueCommand)]
    assert all(m == WheelTorqueCommand(0.0, 0.0) for t, m in targets if t > start + 0.2)
    beats = [(t, m) for t, m in sent if isinstance(m, Heartbeat)]
    assert all(not m.arm for t, m in beats if t > start + 0.2)   # disarmed: the board sees the silence
    assert h.core.counters.command_timeouts == 1
    h.core.on_command(0.5, 0.5, h.t)                              # a fresh command arms again at once
    assert h.link.take() == [Heartbeat(arm=True), WheelTorqueCommand(0.5, 0.5)]


def test_a_stale_command_disarms_the_board():
    h = Harness(command_timeout_s=0.1).ready()
    h.core.on_command(1.5, 1.0, h.t)
    h.telemetry(ARMED)
    h.link.take()
    start = h.t
    while h.t < start + 0.2:
        h.telemetry(ARMED, dt_s=0.002)
        h.core.tick(h.t)
    sent = h.link.take()
    assert WheelTorqueCommand(0.0, 0.0) in sent
    assert not [m for m in sent[sent.index(WheelTorqueCommand(0.0, 0.0)):] if isinstance(m, Heartbeat) and m.arm]


def test_a_silent_board_is_disarmed_until_telemetry_returns_and_a_fresh_command_arrives():
    h = Harness(telemetry_timeout_s=0.1).ready()
    h.core.on_command(1.0, 1.0, h.t)
    h.telemetry(ARMED)
    last = h.t
    h.link.take()
    commands = []
    while h.t < last + 0.3:                       # half a frame, then nothing: commands keep coming
        h.t = round(h.t + 0.005, 9)
        h.core.on_command(1.0, 1.0, h.t)
        h.core.tick(h.t)
        commands += [(h.t, m) for m in h.link.take()]
    late = [m for t, m in commands if t > last + 0.1 + 0.005]   # detected at the next tick
    assert late and all(m == WheelTorqueCommand(0.0, 0.0) or m == Heartbeat(arm=False) for m in late)
    assert Heartbeat(arm=False) in late and 'no telemetry' in h.core.last_revocation
    h.telemetry(ARMED)                            # telemetry returns: still disarmed
    h.core.tick(h.t + 0.03)
    assert not any(isinstance(m, Heartbeat) and m.arm for m in h.link.take())
    h.core.on_command(0.5, 0.5, h.t + 0.031)      # ... until a fresh command
    assert h.link.take() == [Heartbeat(arm=True), WheelTorqueCommand(0.5, 0.5)]


def test_a_late_hello_answering_a_repeated_ping_is_not_a_restart():
    h = Harness(handshake_retry_s=0.25)
    h.core.on_connected(1.0)
    h.at(1.0).heartbeats(1.6)                     # PINGs at 1.0, 1.25, 1.5; the board answers 0.4 s late
    h.core.on_message(HELLO, 1.4, seq=17)
    h.core.on_message(Ack(h.link.seq_of(Configure), Configure.TYPE_ID, AckResult.OK), 1.41)
    assert h.core.phase is Phase.READY
    h.core.on_message(HELLO, 1.65, seq=60)        # the answer to the PING of 1.25
    h.core.on_message(HELLO, 1.9, seq=110)        # ... and of 1.5
    assert h.core.phase is Phase.READY and h.core.counters.board_restarts == 0
    assert h.core.counters.hellos_ignored == 2
    h.core.on_message(HELLO, 2.0, seq=0)          # a boot HELLO is the board's first frame: a restart
    assert h.core.counters.board_restarts == 1 and h.core.phase is Phase.IDENTIFYING


def test_an_encoder_jump_or_an_absurd_rate_is_dropped_and_odometry_keeps_its_pose():
    h = Harness()
    h.core.odometry = WheelOdometry.from_robot_params(ROBOT, h.config.drive_limits.max_wheel_rate_rad_s)
    h.ready()
    h.telemetry()
    good = h.telemetry(ticks=(5, 5), rates=(13.0, 13.0))
    assert h.telemetry(ticks=(10**9, 0)) is None                  # was x = 418,879 m
    assert h.telemetry(rates=(3e38, 0.0)) is None                 # was a twist of 2.4e37 m/s
    assert h.core.counters.telemetry_implausible == 2
    assert 'encoder step' in h.core.last_implausible or 'wheel rate' in h.core.last_implausible
    h.counts = [good_count + 5 for good_count in (5, 5)]          # the counts the board really has
    after = h.telemetry(rates=(13.0, 13.0))
    assert after is not None and after.odometry.x_m == pytest.approx(good.odometry.x_m + 5 * TICK_RAD * ROBOT.wheel_radius_m)
    assert h.core.health(h.t)[0] is Level.ERROR                   # reported for a while after
    h.telemetry(dt_s=1.5)
    assert h.core.health(h.t)[0] is Level.OK


@pytest.mark.parametrize('changes, reason', [
    ({'telemetry_timeout_s': 5.0}, 'telemetry_timeout_s must be > 0 and <= 0.5'),
    ({'duty_feedforward_full_nm': 3.0}, 'duty_feedforward_full_nm must be <= the torque limit'),
    ({'telemetry_timeout_s': -1.0}, 'telemetry_timeout_s must be > 0'),
])
def test_new_safety_settings_have_bounds(changes, reason):
    with pytest.raises(ValueError, match=reason):
        BridgeConfig(**changes)
