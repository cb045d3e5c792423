"""The state a command will act on: the measurement predicted over the torques still in flight.

A real-time loop computes its command from a state of some ms ago (the estimate's age at the step)
and the command acts some ms later still (the hop to the motor board and its next cycle: the
controller's `command_latency_s`). From about 10 ms of that delay the AFNNDSC loop chatters by
0.6 N m from one step to the next (bench/bench_command_delay.py, docs/controllers.md §16). Handed the
state predicted to the moment its command acts, by the robot model's nominal body dynamics over the
torques commanded meanwhile (a Smith predictor), the loop behaves as without the delay.

Each step of the prediction moves the pose by the twist (heading at the step's midpoint) and the twist
by the body acceleration (explicit Euler); over an interval where no torque is known the twist is held
(kinematics only: `moved_on`), which is how a timer step without latency compensation moves the
estimate on to its own time (docs/estimation.md §6.1).
"""
from __future__ import annotations

import collections
import math
from typing import Iterator, Optional, Tuple

from wmr_control.geometry import PoseTwist
from wmr_control.model import BodyDynamics

MAX_PREDICTION_HORIZON_S = 0.1
"""Torques are kept for a prediction at most this long; over an older part of the interval (an estimate
this old is stopped by the timeouts anyway) the state is moved on by its twist only."""
MAX_EULER_STEP_S = 0.002
"""Longest Euler step of the dynamic prediction: the lateral tyre channel's time constant is
m·v₀ / (2 C_α) ≈ 1.6 ms at rest (docs/model.md §3.4), faster than a 5 ms control period; explicit Euler
is stable below twice that."""
MAX_COMMANDS = 1000
"""History bound in commands: MAX_PREDICTION_HORIZON_S at 10 kHz (a guard; the time bound acts first)."""

Torques = Tuple[float, float]   # (left, right) [N m]


def _moved_pose(x: float, y: float, yaw: float, v: float, omega: float, eta_dot: float,
                dt_s: float) -> tuple[float, float, float]:
    heading = yaw + 0.5 * omega * dt_s
    c, s = math.cos(heading), math.sin(heading)
    return x + (v * c - eta_dot * s) * dt_s, y + (v * s + eta_dot * c) * dt_s, yaw + omega * dt_s


def moved_on(state: PoseTwist, dt_s: float) -> PoseTwist:
    """The state dt_s later, its pose moved on by its own twist (v, ω, η̇; heading at the interval's
    midpoint: docs/model.md §2's ẋ = v cos θ − η̇ sin θ, ẏ = v sin θ + η̇ cos θ), the twist held. A timer-stepped
    controller compares the reference of its step's time with a measurement some ms older, by an age
    that jitters with the executors; uncorrected, that jitter is a position error of v × age (5-10 mm at
    1 m/s) from one step to the next, which the gains turn into torque chatter (docs/estimation.md §6.1)."""
    x, y, yaw, v, omega, eta_dot = state
    return PoseTwist(*_moved_pose(x, y, yaw, v, omega, eta_dot, dt_s), v, omega, eta_dot)


class CommandHistory:
    """The torques commanded, each with the moment from which it acts (its step's time plus the command
    latency) until the next one acts; bounded to MAX_PREDICTION_HORIZON_S before the newest."""

    def __init__(self) -> None:
        self._commands: collections.deque[tuple[float, float, float]] = collections.deque(maxlen=MAX_COMMANDS)

    def __len__(self) -> int:
        return len(self._commands)

    def clear(self) -> None:
        self._commands.clear()

    def record(self, acts_from_s: float, torque_left_nm: float, torque_right_nm: float) -> None:
        """A command acting from acts_from_s. One not after the newest (a clock stepping back, a step
        repeated) replaces the history: what acted before it is no longer known."""
        commands = self._commands
        if commands and not acts_from_s > commands[-1][0]:
            commands.clear()
        commands.append((acts_from_s, torque_left_nm, torque_right_nm))
        oldest_needed_s = acts_from_s - MAX_PREDICTION_HORIZON_S
        while len(commands) > 1 and commands[1][0] <= oldest_needed_s:
            commands.popleft()   # superseded before the horizon's start

    def segments(self, from_s: float, to_s: float) -> Iterator[tuple[float, Optional[Torques]]]:
        """(duration, (left, right) or None where no command is known) covering from_s to to_s in order."""
        t = from_s
        commands = self._commands
        for i, (acts_s, left, right) in enumerate(commands):
            until_s = commands[i + 1][0] if i + 1 < len(commands) else math.inf
            if until_s <= t:
                continue
            if acts_s > t:   # before the first known command (or a gap): unknown
                end = min(acts_s, to_s)
                yield end - t, None
                t = end
            if t >= to_s:
                return
            end = min(until_s, to_s)
            yield end - t, (left, right)
            t = end
            if t >= to_s:
                return
        if t < to_s:
            yield to_s - t, None


def predicted_state(state: PoseTwist, from_s: float, to_s: float, commands: CommandHistory | None = None,
                    dynamics: BodyDynamics | None = None) -> PoseTwist:
    """`state` (of the moment from_s) at to_s: over each interval with a known command by the nominal body
    dynamics under its torques (`dynamics`: wmr_control.model.make_body_dynamics of the robot; moved_on's
    Euler in steps of at most MAX_EULER_STEP_S), elsewhere moved on by its twist in one step. Without
    commands: moved_on(state, to_s − from_s)."""
    if commands is None or dynamics is None or not commands:
        return moved_on(state, to_s - from_s)
    x, y, yaw, v, omega, eta_dot = state
    stage_inputs, rate = dynamics
    for duration_s, torques in commands.segments(from_s, to_s):
        if torques is None:
            x, y, yaw = _moved_pose(x, y, yaw, v, omega, eta_dot, duration_s)
            continue
        left, right = torques
        inputs = stage_inputs(right, left)
        steps = max(1, math.ceil(duration_s / MAX_EULER_STEP_S - 1e-9))
        dt_s = duration_s / steps
        for _ in range(steps):
            v_dot, omega_dot, eta_ddot = rate(v, omega, eta_dot, inputs)
            x, y, yaw = _moved_pose(x, y, yaw, v, omega, eta_dot, dt_s)
            v, omega, eta_dot = v + v_dot * dt_s, omega + omega_dot * dt_s, eta_dot + eta_ddot * dt_s
    return PoseTwist(x, y, yaw, v, omega, eta_dot)
