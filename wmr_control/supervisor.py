"""What the controller node decides each step, without ROS: safety conditions, timing, state assembly.

The node feeds in what arrives (odometry, IMU, reference, e-stop) with its time; `step(now_s)` then
either runs the tracking controller or commands zero torque with the reason (interfaces.md, issue
"Safety": no trajectory yet, trajectory finished with `on_trajectory_end = stop`, odometry or IMU
older than its timeout, a non-finite value, e-stop). The controller's state is built as docs/controllers.md §15
says: pose and v from odometry, yaw rate from the IMU gyro when one is present, lateral slip speed from
the odometry twist (`slip_source = odom`), from the IMU observer (`imu`) or not at all (`none`, slip
compensation off). A step later than the odometry's stamp (a timer step) moves that state on by its own
twist to the step's time (latency_compensation.moved_on). With `command_latency_s` > 0 (the wall-clock
graphs) the state is predicted instead to the moment the step's command will act, over the torques
commanded meanwhile by the robot model's nominal body dynamics, and the controller tracks the reference
of that moment (a Smith predictor: latency_compensation.py, docs/controllers.md §16).

Stamps: a message stamped more than `future_stamp_tolerance_s` after it arrived (node clock) is
refused and counted, and a measurement's age is the larger of (now − stamp) and (now − arrival), so
neither a stamp from the future nor a stamp from the past hides that the source went silent.

Frames: odometry whose frame_id is not `world_frame` (the reference's frame), or is empty (malformed),
is refused and counted, and zero torque is commanded with the reason until odometry in that frame
arrives: an estimate in `odom` tracked against a reference in `map` would drive the robot on a mixed
frame (docs/interfaces.md "Controller inputs").

The reference is checked at reception (set_trajectory): a speed, acceleration or jump between points
beyond the robot's limits refuses it with the reason. A tracking error beyond `max_tracking_error_m`
(beyond the starting error plus that limit while capturing a reference the robot started away from)
stops the robot with ERROR until a new reference or a reset.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from wmr_common.config import config_file, ros_parameters
from wmr_common.health import Level
from wmr_common.parameters import FLOAT, STR, Param, check_fields, require_number
from wmr_control.geometry import PoseTwist, wrap_angle
from wmr_control.latency_compensation import CommandHistory, predicted_state
from wmr_control.model import make_body_dynamics
from wmr_control.slip_observer import SlipObserver
from wmr_control.tracking import ControlOutput, ReferenceSample, TrackingController
from wmr_control.trajectories import DensePoints, DenseSampler, reference_problem

SLIP_SOURCES = ('odom', 'imu', 'none')
CONTINUATION_TOLERANCE = (1e-3, 1e-3, 1e-3)
"""Position [m], heading [rad] and speed [m/s] within which a new reference passes through the current
one at the step time, for it to count as a continuation (docs/interfaces.md "Continuation")."""
TRAJECTORY_END_ACTIONS = ('stop', 'hold')
NO_TRAJECTORY = 'no trajectory received yet'
MAX_TRACKING_ERROR_M = 10.0
CAPTURE_HOLD_S = 1.0   # the error within half the limit this long: the reference is captured



class ImuSample(NamedTuple):
    """Gyro z [rad/s] and specific force in imu_link [m/s²]."""

    gyro_z: float
    accel_x: float
    accel_y: float


class StepResult(NamedTuple):
    torque_left_nm: float
    torque_right_nm: float
    health: Level
    reason: str                                # '' while tracking
    reference: ReferenceSample | None          # the sampled reference, when there is one
    output: ControlOutput | None               # the controller's output, when it ran


MAX_TIMEOUT_S = 0.5
"""Upper bound of every staleness limit and of the future-stamp tolerance: older inputs than this must
never drive the wheels (issue 10.3)."""
MAX_COMMAND_LATENCY_S = 0.05
"""Upper bound of `command_latency_s` (measured on the mock-hardware graph: 0-1.5 ms, docs/controllers.md
§16): half the torque history the prediction keeps (latency_compensation.MAX_PREDICTION_HORIZON_S)."""
SUPERVISOR_PARAMETERS = (
    Param('slip_source', STR, 'odom', 'lateral slip speed from: odom (twist linear.y) | imu (observer) | none',
          choices=SLIP_SOURCES, dynamic=True),
    Param('odom_timeout_s', FLOAT, 0.1, 'older odometry commands zero torque', 's', gt=0, le=MAX_TIMEOUT_S,
          dynamic=True),
    Param('imu_timeout_s', FLOAT, 0.1, 'older IMU data (once an IMU was seen) commands zero torque', 's', gt=0,
          le=MAX_TIMEOUT_S, dynamic=True),
    Param('future_stamp_tolerance_s', FLOAT, 0.05, 'odometry or IMU stamped further than this ahead of the node clock '
          'at arrival is refused (logged, counted in diagnostics refused_future_stamps)', 's', gt=0, le=MAX_TIMEOUT_S, dynamic=True),
    Param('max_tracking_error_m', FLOAT, 1.0, 'a larger position error stops the robot (ERROR, latched until a new '
          'reference or controller/reset)', 'm', gt=0,
          le=MAX_TRACKING_ERROR_M, dynamic=True),
    Param('on_trajectory_end', STR, 'stop', 'stop: zero torque after the last point | hold: hold the last point',
          choices=TRAJECTORY_END_ACTIONS, dynamic=True),
    Param('command_latency_s', FLOAT, 0.0, "from a step to when its command acts on the wheels; > 0: the state is "
          'predicted over the torques in flight to that moment, against the reference of that moment (0: off; '
          'the wall-clock launch files set it, docs/controllers.md §16)', 's', ge=0, le=MAX_COMMAND_LATENCY_S),
)


@dataclass(frozen=True)
class SupervisorConfig:
    slip_source: str = 'odom'
    odom_timeout_s: float = 0.1
    imu_timeout_s: float = 0.1
    on_trajectory_end: str = 'stop'
    future_stamp_tolerance_s: float = 0.05
    max_tracking_error_m: float = 1.0
    command_latency_s: float = 0.0
    reference_max_speed_m_s: float = math.inf          # the robot's limits (controller_node: config/*.yaml)
    reference_max_acceleration_m_s2: float = math.inf
    world_frame: str = 'odom'                          # the reference's frame (controller_node's world_frame)

    def __post_init__(self) -> None:
        check_fields(self, SUPERVISOR_PARAMETERS)
        for name in ('reference_max_speed_m_s', 'reference_max_acceleration_m_s2'):   # inf: no limit
            if getattr(self, name) != math.inf:
                object.__setattr__(self, name, require_number(name, getattr(self, name), gt=0))
        if not isinstance(self.world_frame, str) or not self.world_frame:
            raise ValueError(f'world_frame must be a non-empty string, got {self.world_frame!r}')


class OdometryFrameRefused(ValueError):
    """Odometry in another frame than the reference's: refused, and the step commands zero torque."""


def odometry_frame_problem(frame_id: str, world_frame: str) -> str:
    """'' if odometry in frame_id may be tracked against a reference in world_frame, else the reason. An
    empty frame_id is malformed (a header's frame_id names the frame the data is in), not a wildcard."""
    if not frame_id:
        return f"odometry without a frame_id (the reference is in '{world_frame}'): refused"
    if frame_id != world_frame:
        return (f"odometry in frame '{frame_id}', the reference in '{world_frame}': refused (a remapping to "
                'the wrong source?)')
    return ''


def robot_reference_limits(robot) -> tuple[float, float]:
    """(max speed [m/s], max acceleration [m/s²]) a reference may ask of the robot: the drive's fastest
    plausible wheel (config/motor.yaml `drive_limits.max_wheel_rate_rad_s`) times the wheel radius, and
    both wheels' torque limit over r·m (config/robot.yaml)."""
    max_wheel_rate = ros_parameters(config_file('motor.yaml'))['drive_limits']['max_wheel_rate_rad_s']
    return (max_wheel_rate * robot.wheel_radius_m,
            2 * robot.torque_limit_nm / (robot.wheel_radius_m * robot.mass_kg))


class ControlSupervisor:
    """Holds the latest inputs and runs one guarded control step at a time."""

    def __init__(self, controller: TrackingController, config: SupervisorConfig | None = None) -> None:
        self.controller = controller
        self.config = config if config is not None else SupervisorConfig()
        self.slip_observer = SlipObserver(controller.robot)
        self._points: DensePoints | None = None
        self._sampler: DenseSampler | None = None   # samples self._points
        self._incoming: tuple[DensePoints, float | None, DenseSampler] | None = None   # taken at the next step
        self.continuations = 0   # references taken without a reset (docs/interfaces.md "Continuation")
        self.new_runs = 0
        self._requested_start_s: float | None = None
        self.start_s: float | None = None
        self._odom: PoseTwist | None = None
        self._odom_t = self._odom_arrival = -math.inf
        self._imu: ImuSample | None = None
        self._imu_t = self._imu_arrival = -math.inf
        self.refused_future_stamps = 0   # odometry and IMU messages stamped too far ahead
        self.refused_odometry_frames = 0   # odometry not in world_frame (or with no frame_id)
        self._odom_refused = ''          # why the latest odometry was refused ('' : it was taken)
        self._error_bound_m = math.inf   # the tracking error allowed now (see _check_tracking_error)
        self._inside_since_s = math.inf  # since when the error has stayed within half the limit
        self._tracking_lost = ''         # latched reason, until a new reference or a reset
        self.intake = ''                 # a new reference is being decoded: zero torque meanwhile if none is in use
        self._last_step_s: float | None = None   # None: the next step starts the controller afresh
        self._observer_t = -math.inf
        self.estop = False
        self._commands = CommandHistory()   # with command_latency_s > 0: the torques commanded, as they act
        self._dynamics = (None, None)       # (robot, its make_body_dynamics) for the prediction

    # --- inputs -------------------------------------------------------------------------------

    def set_trajectory(self, points: DensePoints, start_s: float | None, sampler: DenseSampler | None = None) -> None:
        """A new reference; start_s None = it starts when taken (a zero header stamp). `sampler`:
        DenseSampler(points) built beforehand (its lists cost O(n): the controller node builds it on
        its decoder thread, off the executor).

        It is taken at the next step at or after start_s; until then the reference in use stays (with
        none in use, or a zero stamp: at the next step). So the step that takes it is a function of the
        stamps, not of when it arrived (docs/interfaces.md "Continuation"). At that step it is a
        continuation of the reference being tracked if it passes through it (CONTINUATION_TOLERANCE, see
        _continues): the controller keeps its filters and adaptive weights. Anything else is a new run,
        which starts afresh. A later set_trajectory replaces one still waiting.
        Raises ValueError with the reason, keeping the previous reference, if it is implausible.
        """
        cfg = self.config
        problem = reference_problem(points, cfg.reference_max_speed_m_s, cfg.reference_max_acceleration_m_s2)
        if problem:
            raise ValueError(f'reference refused: {problem}')
        self._incoming = (points, start_s, sampler if sampler is not None else DenseSampler(points))
        self.intake = ''

    def _continues(self, sampler: DenseSampler, start_s: float | None, now_s: float) -> bool:
        """Whether (the points of sampler, start_s), taken at the step now_s, continue the reference being
        tracked: whether they pass through it where they start, if that is after the previous step (a
        reference taken at its first step, as a spliced one; comparing at now_s would count the steps of
        acceleration and ω_d over the part of a period since the stamp), else at now_s."""
        if self._last_step_s is None or self._points is None or self.start_s is None or start_s is None:
            return False   # nothing being tracked, or a zero stamp (start when received): a new run
        at_s = start_s if self._last_step_s < start_s <= now_s else now_s
        old_sampler, t_old, t_new = self._sampler, at_s - self.start_s, at_s - start_s
        if not (old_sampler.start_s <= t_old <= old_sampler.end_s and sampler.start_s <= t_new <= sampler.end_s):
            return False
        old, new = old_sampler.sample(t_old), sampler.sample(t_new)
        position_tol, yaw_tol, speed_tol = CONTINUATION_TOLERANCE
        return (math.hypot(new.x - old.x, new.y - old.y) <= position_tol
                and abs(wrap_angle(new.yaw - old.yaw)) <= yaw_tol and abs(new.speed - old.speed) <= speed_tol)

    def _incoming_due(self, now_s: float) -> bool:
        """Whether the waiting reference is taken at the step now_s (set_trajectory)."""
        start_s = self._incoming[1]
        return self._points is None or start_s is None or start_s <= now_s

    @property
    def waiting_start_s(self) -> float | None:
        """The stamp of a reference waiting for its start while another is in use (None: none waits)."""
        return None if self._incoming is None or self._points is None else self._incoming[1]

    def _take_incoming(self, now_s: float) -> None:
        points, start_s, sampler = self._incoming
        self._incoming = None
        if self._continues(sampler, start_s, now_s):
            self.continuations += 1
        else:
            self.new_runs += 1
            self._error_bound_m = math.inf   # a new run: a new capture
            if self._last_step_s is not None:
                self.controller.reset()
                self._last_step_s = None
        self._points, self._requested_start_s, self.start_s = points, start_s, start_s
        self._sampler = sampler
        self._tracking_lost = ''

    def _check_stamp(self, what: str, t_s: float, received_s: float) -> None:
        ahead = t_s - received_s
        if not ahead <= self.config.future_stamp_tolerance_s:   # also NaN
            self.refused_future_stamps += 1
            raise ValueError(f'{what} stamped {ahead:.3f} s ahead of the clock (tolerance '
                             f'{self.config.future_stamp_tolerance_s:g} s): refused')

    @property
    def has_reference(self) -> bool:
        """A reference is in use or waits to be taken at the next step."""
        return self._points is not None or self._incoming is not None

    def set_odometry(self, t_s: float, odometry: PoseTwist, received_s: float | None = None,
                     frame_id: str | None = None) -> None:
        """Odometry stamped t_s that arrived at received_s (node clock; None: at its stamp, as in a
        lockstep loop) in frame_id (None: a caller without messages, the offline loop: not checked).
        Raises ValueError, keeping the previous odometry, if it is stamped too far ahead; raises
        OdometryFrameRefused if it is not in world_frame, and the steps command zero torque with the
        reason until odometry in world_frame arrives."""
        received_s = t_s if received_s is None else received_s
        self._check_stamp('odometry', t_s, received_s)
        problem = '' if frame_id is None else odometry_frame_problem(frame_id, self.config.world_frame)
        self._odom_refused = problem
        if problem:
            self.refused_odometry_frames += 1
            raise OdometryFrameRefused(problem)
        self._odom, self._odom_t, self._odom_arrival = odometry, t_s, received_s

    def set_imu(self, t_s: float, imu: ImuSample, received_s: float | None = None) -> None:
        """An IMU sample; like set_odometry."""
        received_s = t_s if received_s is None else received_s
        self._check_stamp('IMU', t_s, received_s)
        self._imu, self._imu_t, self._imu_arrival = imu, t_s, received_s

    def _update_slip_observer(self) -> None:
        """Advance the IMU slip observer with the latest IMU sample and odometry speed, once per sample."""
        t, imu = self._imu_t, self._imu
        if imu is None or self._odom is None or t <= self._observer_t:
            return
        try:
            self.slip_observer.update(self._odom.v, imu.gyro_z, imu.accel_y, t - self._observer_t)
        except ValueError:
            self.slip_observer.reset()   # a non-finite sample: start the estimate again
        self._observer_t = t

    def reset(self) -> None:
        """Clear the controller's filters and adaptive weights; a zero-stamp reference restarts now."""
        self.controller.reset()
        self.slip_observer.reset()
        self._observer_t = -math.inf
        self.start_s = self._requested_start_s
        self._last_step_s = None
        self._tracking_lost = ''
        self._error_bound_m = math.inf
        self._commands.clear()

    # --- the step -----------------------------------------------------------------------------

    def _record(self, now_s: float, torque_left_nm: float, torque_right_nm: float) -> None:
        """The step's command, acting from now + command_latency_s (kept only with a latency)."""
        latency_s = self.config.command_latency_s
        if latency_s > 0:
            self._commands.record(now_s + latency_s, torque_left_nm, torque_right_nm)

    def _zero(self, now_s: float, reason: str, health: Level = Level.ERROR, reference=None,
              output=None) -> StepResult:
        """Zero torque; tracking resumes later from a fresh controller state (no filter or weight
        update is integrated over the time the wheels were not driven). The prediction knows the zero."""
        if self._last_step_s is not None:
            self.controller.reset()
            self._last_step_s = None
        self._record(now_s, 0.0, 0.0)
        return StepResult(0.0, 0.0, health, reason, reference, output)

    def _predicted(self, state: PoseTwist, acts_s: float) -> PoseTwist | str:
        """The odometry's state at acts_s: over the commands recorded (latency_compensation.predicted_state),
        or the reason there is none (an infinite rate, or Euler steps diverging under extreme robot
        constants: the cosine of an infinite heading raises)."""
        robot, dynamics = self._dynamics
        if robot is not self.controller.robot:
            robot = self.controller.robot
            dynamics = make_body_dynamics(robot)
            self._dynamics = (robot, dynamics)
        try:
            return predicted_state(state, self._odom_t, acts_s, self._commands, dynamics)
        except (ValueError, OverflowError) as error:
            return f'the state predicted to the command\'s moment is not finite ({error})'

    def _measured_state(self, now_s: float, acts_s: float) -> PoseTwist | str:
        """The controller's state at acts_s (when the step's command acts), or the reason there is none."""
        cfg, odom = self.config, self._odom
        if self._odom_refused:
            return self._odom_refused
        if odom is None:
            return 'no odometry received yet'
        odom_age = now_s - min(self._odom_t, self._odom_arrival)
        if not odom_age <= cfg.odom_timeout_s:
            return f'odometry is {odom_age:.3f} s old (timeout {cfg.odom_timeout_s} s)'
        imu_present = self._imu is not None
        imu_age = now_s - min(self._imu_t, self._imu_arrival)
        if (imu_present or cfg.slip_source == 'imu') and not imu_age <= cfg.imu_timeout_s:
            age = 'never received' if not imu_present else f'{imu_age:.3f} s old'
            return f'IMU is {age} (timeout {cfg.imu_timeout_s} s)'
        omega = self._imu.gyro_z if imu_present else odom.omega
        if cfg.slip_source == 'odom':
            lateral = odom.lateral_speed
        elif cfg.slip_source == 'imu':
            self._update_slip_observer()
            lateral = self.slip_observer.lateral_speed
        else:
            lateral = 0.0
        state = PoseTwist(odom.x, odom.y, odom.yaw, odom.v, omega, lateral)
        if acts_s > self._odom_t:   # a timer step after the odometry's moment, or a latency: the state then
            state = self._predicted(state, acts_s)
            if isinstance(state, str):
                return state
        if not all(map(math.isfinite, state)):
            return f'measured state not finite: {tuple(state)!r}'
        return state

    def _references(self, now_s: float, acts_s: float) -> tuple[ReferenceSample | str, ReferenceSample | None]:
        """(the reference the step's command tracks: of acts_s, or the reason there is none; the reference
        of the step's time now_s, which the node publishes as controller/reference, or None). A zero-stamp
        reference starts at the step that first samples it."""
        if self.start_s is None:
            self.start_s = now_s
        reference = self._reference(acts_s)
        published = reference if acts_s == now_s else self._reference(now_s)
        return reference, published if not isinstance(published, str) else None

    def _reference(self, t_s: float) -> ReferenceSample | str:
        points = self._sampler
        t = t_s - self.start_s
        first, last = points.start_s, points.end_s
        if t < first:
            return f'trajectory starts in {first - t:.3f} s'
        if t > last:
            if self.config.on_trajectory_end == 'stop':
                return 'trajectory finished'
            x, y, yaw, _, _ = points.pose_and_rates(last)   # hold: the last point, at rest
            return ReferenceSample(x, y, yaw, 0.0, 0.0)
        return ReferenceSample(*points.pose_and_rates(t))

    def _check_tracking_error(self, output: ControlOutput, now_s: float) -> str:
        """'' while the position error is within the bound: `max_tracking_error_m` once the robot has
        captured the reference (within half the limit for CAPTURE_HOLD_S), and until then max(starting
        error, limit) + limit: a robot starting at rest lags a moving reference at first (the paper's
        line and lemniscate runs reach 1.9 m and 1.7 m before they converge; afterwards < 0.2 m)."""
        limit = self.config.max_tracking_error_m
        error = math.hypot(output.signals.e_x_m, output.signals.e_y_m)
        if self._error_bound_m == math.inf:
            self._error_bound_m, self._inside_since_s = max(error, limit) + limit, math.inf
        if error <= limit / 2:
            self._inside_since_s = min(self._inside_since_s, now_s)
        elif self._error_bound_m != limit:
            self._inside_since_s = math.inf
        if now_s - self._inside_since_s >= CAPTURE_HOLD_S:
            self._error_bound_m = limit   # captured: from now on the limit itself
        if error > self._error_bound_m:
            return (f'tracking error {error:.3f} m beyond {self._error_bound_m:.3f} m: stopped until a new '
                    'reference or a reset')
        return ''

    def step(self, now_s: float) -> StepResult:
        """One control step at time now_s (sim time or the node clock); its command acts at
        now_s + command_latency_s."""
        if self._incoming is not None and self._incoming_due(now_s):
            self._take_incoming(now_s)
        if self.estop:
            return self._zero(now_s, 'e-stop active')
        if self.intake and self._points is None:   # with a reference in use, it goes on meanwhile
            return self._zero(now_s, self.intake, Level.WARN)
        if self._points is None:
            return self._zero(now_s, NO_TRAJECTORY)
        acts_s = now_s + self.config.command_latency_s
        if self._tracking_lost:   # the reference goes on being published, so a run can be followed
            return self._zero(now_s, self._tracking_lost, reference=self._references(now_s, acts_s)[1])
        measured = self._measured_state(now_s, acts_s)
        if isinstance(measured, str):
            return self._zero(now_s, measured)
        reference, published = self._references(now_s, acts_s)
        if isinstance(reference, str):
            waiting = reference.startswith('trajectory starts')
            return self._zero(now_s, reference, Level.WARN if waiting else Level.ERROR, reference=published)
        dt_s = 0.0 if self._last_step_s is None else now_s - self._last_step_s
        output = self.controller.step(measured, reference, dt_s)
        if output.fault_reason:
            return self._zero(now_s, output.fault_reason, reference=published, output=output)
        lost = self._check_tracking_error(output, now_s)
        if lost:
            self._tracking_lost = lost
            return self._zero(now_s, lost, reference=published, output=output)
        self._last_step_s = now_s
        self._record(now_s, output.torque_left_nm, output.torque_right_nm)
        return StepResult(output.torque_left_nm, output.torque_right_nm, Level.OK, '', published, output)
