"""`wmr analyze`: a recorded bag -> the run's metrics and plot data (pure: mcap + mcap_ros2, no rclpy).

The bag is read file by file up to its last complete chunk (a killed recorder's bag included, with a
note of what was lost); messages are decoded with mcap_ros2 from the schemas the bag carries. The
control steps are joined on their stamps exactly as RunMonitor joins them live, so a lockstep run
analysed from its bag gives the live figures to the bit.
"""
from __future__ import annotations

import bisect
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from mcap_ros2.decoder import DecoderFactory

from wmr_bringup.bag_inspection import BagReport, scan_bag
from wmr_bringup.metrics import (NS_PER_S, EstimatorErrors, Metrics, Run, compute_metrics, estimator_errors,
                                 interpolated_rows, join_on_stamps, pose_twist_row, rebuilt_reference,
                                 stamped_odometry_row)
from wmr_common.cdr_messages import joint_state_from_cdr
from wmr_common.wheel_command import wheel_torques_from_command
from wmr_control.trajectory_msgs_codec import points_from_cdr

MEASURED_TOPICS = ('ground_truth/odom', 'odom')   # ground truth when a simulator recorded it
REFERENCE_TOPIC, COMMAND_TOPIC, STATE_TOPIC = 'controller/reference', 'cmd_wheel_effort', 'controller/state'
TRAJECTORY_TOPIC = 'trajectory'
ESTIMATE_TOPIC = 'odometry/filtered'
TOPIC_TYPES = {**dict.fromkeys((*MEASURED_TOPICS, REFERENCE_TOPIC, ESTIMATE_TOPIC), 'nav_msgs/msg/Odometry'),
               COMMAND_TOPIC: 'sensor_msgs/msg/JointState', STATE_TOPIC: 'std_msgs/msg/Float64MultiArray',
               TRAJECTORY_TOPIC: 'trajectory_msgs/msg/MultiDOFJointTrajectory'}   # docs/interfaces.md


@dataclass
class BagAnalysis:
    label: str                                  # the controller (custom_data) or the bag's name
    run: Run
    metrics: Metrics
    measured_topic: str
    signals: dict[str, np.ndarray] = field(default_factory=dict)   # controller/state by field name, and 't'
    notes: list[str] = field(default_factory=list)
    report: BagReport | None = None
    estimator: EstimatorErrors | None = None    # when the bag has odometry/filtered and ground truth
    estimate_rows: dict = field(default_factory=dict)   # {stamp_ns: (x, y, yaw, v, η̇)} of odometry/filtered
    truth_rows: dict = field(default_factory=dict)
    start_ns: int = 0


def _matches(topic: str, wanted: str) -> bool:
    """A recorded topic is the wanted relative name under any namespace."""
    return topic == '/' + wanted or topic.endswith('/' + wanted)


def _stamp_ns(msg) -> int:
    return msg.header.stamp.sec * NS_PER_S + msg.header.stamp.nanosec


def _shares_clock(rows: dict, stamps) -> bool:
    """Whether rows were sampled at (most of) these stamps, as in lockstep; on a clock of its own (mock_board's
    truth, a timer step's odometry) a stamp may still coincide to the ns now and then (1 in 7000 once)."""
    return 2 * len(stamps.keys() & rows.keys()) > len(stamps)


def hold_measurements(measured: dict, stamps) -> dict:
    """`measured` rows re-keyed to `stamps`: for each, the newest measurement stamped at or before it
    (a timer-stepped controller computes on the latest odometry, whose stamp is not the step's)."""
    keys = sorted(measured)
    held = {}
    for stamp in stamps:
        i = bisect.bisect_right(keys, stamp) - 1
        if i >= 0:
            held[stamp] = measured[keys[i]]
    return held


def _reference(rows: dict, notes: list[str]) -> tuple[dict, int]:
    """The reference at each commanded stamp, and its start.

    controller/reference when it was recorded at every step (or no `trajectory` was); otherwise (the
    debug outputs reduced or off) rebuilt from the recorded `trajectory` messages, with the recorded
    controller/reference samples saying which one was in use from when (metrics.rebuilt_reference).
    """
    recorded, commands = rows[REFERENCE_TOPIC], rows[COMMAND_TOPIC]
    if recorded and set(commands) <= set(recorded) or not rows[TRAJECTORY_TOPIC]:
        return recorded, min(recorded)
    trajectories = []
    for _, serialized in sorted(rows[TRAJECTORY_TOPIC].items()):
        try:
            start_ns, points = points_from_cdr(serialized)
            trajectories.append((start_ns or None, points))
        except ValueError:
            pass   # the controller refused it too
    if not recorded:
        # no sample says when the reference started: a zero-stamp one is taken to start at the first command
        start_ns = trajectories[-1][0] if trajectories[-1][0] is not None else min(commands)
        if trajectories[-1][0] is None:
            notes.append('no controller/reference recorded: the reference is taken to start at the first command')
        return rebuilt_reference([(start_ns, trajectories[-1][1])], {}, commands)[0], start_ns
    reference, unexplained = rebuilt_reference(trajectories, recorded, set(commands))
    if unexplained == len(recorded):
        # a zero-stamp reference the controller took before its first step (a real-time graph whose
        # estimate came later): its start is unknown, so the steps with a recorded sample are scored
        notes.append(f'no recorded {TRAJECTORY_TOPIC} explains the recorded {REFERENCE_TOPIC}: scored on the '
                     f'{len(set(commands) & set(recorded))} of {len(commands)} commanded steps that have one')
        return recorded, min(recorded)
    if unexplained:
        notes.append(f'{unexplained} of {len(recorded)} recorded {REFERENCE_TOPIC} samples match no recorded '
                     f'{TRAJECTORY_TOPIC} (on_trajectory_end hold, or a reference the recorder missed)')
    return reference, min(recorded)


def _odometry_row(rows: dict, data: bytes, pose_only: bool) -> None:
    stamp_ns, row = stamped_odometry_row(data, pose_only)
    rows[stamp_ns] = row


def _command_row(rows: dict, data: bytes, _: bool) -> None:
    msg = joint_state_from_cdr(data)
    try:
        rows[msg.stamp_ns] = wheel_torques_from_command(msg)
    except ValueError:
        pass   # not a wheel command


# wmr_common/cdr_messages.py's decoders for the per-step topics: the generic mcap_ros2 decoder builds
# every field of every message in Python (most of the analysis' time, docs/simulator.md "Speed")
FAST_DECODERS = {'nav_msgs/msg/Odometry': _odometry_row, 'sensor_msgs/msg/JointState': _command_row}


def analyze_bag(path: Path | str, window: tuple[float, float] | None = None) -> BagAnalysis:
    """Metrics of the run recorded in a bag folder or a bare .mcap; ValueError says what is missing."""
    path = Path(path)
    if not path.exists():
        raise ValueError(f'no bag at {path}')
    decoders, rows = {}, {name: {} for name in (*MEASURED_TOPICS, REFERENCE_TOPIC, COMMAND_TOPIC, STATE_TOPIC,
                                                TRAJECTORY_TOPIC, ESTIMATE_TOPIC)}
    factory = DecoderFactory()
    layout: list[str] = []
    foreign: dict[str, str] = {}   # topic -> why: a contract topic recorded with another type is not read

    by_length = sorted(rows, key=len, reverse=True)   # '/ground_truth/odom' is not 'odom'

    def on_channel(channel, schema) -> None:
        name = next((n for n in by_length if _matches(channel.topic, n)), None)
        type_name = None if schema is None else schema.name
        if name is not None and type_name != TOPIC_TYPES[name]:
            foreign[channel.topic] = f'{channel.topic} is {type_name or "without a schema"}, not {TOPIC_TYPES[name]}: ignored'
        elif name is not None:
            fast = FAST_DECODERS.get(schema.name) if schema is not None and channel.message_encoding == 'cdr' else None
            decoders[channel.id] = (name, factory.decoder_for(channel.message_encoding, schema), fast)

    odometry_kept: list = []   # (channel, message) of `odom`: decoded only when the bag has no ground truth

    def on_message(channel, message) -> None:
        name, decode, fast = decoders[channel.id]
        if name == MEASURED_TOPICS[1]:
            odometry_kept.append((channel, message))
            return
        decode_message(name, decode, fast, message)

    def decode_message(name, decode, fast, message) -> None:
        if name == TRAJECTORY_TOPIC:   # decoded later, as the controller decodes it
            rows[name][message.log_time] = bytes(message.data)
            return
        if fast is not None and name != STATE_TOPIC:
            try:   # the few fields read, straight from the bytes, as the run monitor reads them live
                fast(rows[name], message.data, name == REFERENCE_TOPIC)
                return
            except ValueError:
                pass   # not little-endian CDR as rmw_fastrtps writes it: the generic decoder's turn
        msg = decode(message.data)
        if name == STATE_TOPIC:
            if not layout and msg.layout.dim:
                layout.extend(msg.layout.dim[0].label.split(','))
            rows[name][message.log_time] = tuple(msg.data)
        elif name == COMMAND_TOPIC:
            try:
                rows[name][_stamp_ns(msg)] = wheel_torques_from_command(msg)
            except ValueError:
                pass   # not a wheel command
        elif name == REFERENCE_TOPIC:
            rows[name][_stamp_ns(msg)] = pose_twist_row(msg)[:3]
        else:
            rows[name][_stamp_ns(msg)] = pose_twist_row(msg)

    try:
        # only the needed topics' messages are built and decoded (not /clock, imu/data, joint_states, ...)
        report = scan_bag(path, on_channel, on_message, wanted=lambda channel: decoders.get(channel.id, (0, None))[1] is not None)
    except (OSError, KeyError) as error:
        raise ValueError(f'{path}: not a readable bag ({error})') from None
    if not rows[MEASURED_TOPICS[0]]:
        for channel, message in odometry_kept:
            decode_message(*decoders[channel.id], message)
    notes = list(foreign.values())
    if report.truncated:
        notes.append(f'bag truncated (recorder stopped without closing it): {report.message_count} messages '
                     f'recovered from the complete chunks, {report.lost_bytes} bytes at the end unreadable')
    measured_topic = next((t for t in MEASURED_TOPICS if rows[t]), None)
    has_reference = bool(rows[REFERENCE_TOPIC]) or bool(rows[TRAJECTORY_TOPIC])
    missing = [t for t, present in (('ground_truth/odom or odom', measured_topic),
                                    (f'{REFERENCE_TOPIC} or {TRAJECTORY_TOPIC}', has_reference),
                                    (COMMAND_TOPIC, rows[COMMAND_TOPIC])) if not present]
    if missing:
        raise ValueError(f'{path}: the bag has no {", ".join(missing)} '
                         f'(topics: {", ".join(sorted(report.topic_message_counts)) or "none"})'
                         + ''.join(f'; {note}' for note in foreign.values()))
    reference, start_ns = _reference(rows, notes)
    measured, truth = rows[measured_topic], rows['ground_truth/odom']
    if rows[ESTIMATE_TOPIC] and truth and not _shares_clock(truth, rows[ESTIMATE_TOPIC]):   # mock_board's own clock
        truth = interpolated_rows(truth, rows[ESTIMATE_TOPIC])
    if not _shares_clock(measured, rows[COMMAND_TOPIC]):
        if measured_topic == 'ground_truth/odom':
            measured = interpolated_rows(measured, rows[COMMAND_TOPIC])
            notes.append('ground truth on its own clock: interpolated at each control step and estimate')
        else:
            measured = hold_measurements(measured, rows[COMMAND_TOPIC])
            notes.append('controller stepped on its timer: each step joined with the newest odometry at or before it')
    run = join_on_stamps(measured, reference, rows[COMMAND_TOPIC], start_ns)
    if window is None:
        window = (run.t[-1] / 2, run.t[-1])
    metrics = compute_metrics(run, window)
    signals = {}
    if rows[STATE_TOPIC] and layout:
        times = sorted(rows[STATE_TOPIC])
        table = np.array([rows[STATE_TOPIC][t] for t in times], dtype=float)
        signals = {'t': (np.array(times, dtype=np.int64) - start_ns) / NS_PER_S,
                   **{name: table[:, i] for i, name in enumerate(layout)}}
    label = report.custom_data.get('algorithm') or path.stem
    if measured_topic == 'odom':
        notes.append('no ground truth in the bag: errors are against the robot\'s own odometry')
    estimator = None
    if rows[ESTIMATE_TOPIC] and truth:
        estimator = estimator_errors(truth, rows[ESTIMATE_TOPIC], window, start_ns)
    return BagAnalysis(label, run, metrics, measured_topic, signals, notes, report, estimator,
                       rows[ESTIMATE_TOPIC], truth, start_ns)
