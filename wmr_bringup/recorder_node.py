"""`recorder` node: records topics of the graph to a rosbag2 MCAP bag (wmr_bringup.bag_writer).

Raw (serialized) subscriptions feed the CDR bytes straight into the bag. Topics are found by
polling the graph every `discovery_period_s`, so publishers that appear later are recorded from
then on. Each subscription's QoS is chosen to match every publisher seen, as rosbag2 does
(reliable only if all publishers are, transient_local only if all offer it: a latched
`trajectory` published before the recorder started is still captured), and the publishers'
offered QoS is written to the bag as rosbag2 writes it. Schemas come from the installed .msg
files, else from the publisher's `~/get_type_description` service.

Log time is the node clock at the callback: wall time normally, sim time under `use_sim_time`
(so a lockstep run's bag replays at the simulated rate). SIGINT/SIGTERM, or destroying the node,
finish the bag (summary + metadata.yaml); a checkpoint every `flush_period_s` bounds what a SIGKILL
loses. Spin it on the package's EventsExecutor (node_runtime's default): on the SingleThreadedExecutor
it keeps up with only about 3,000 msg/s (docs/recording.md, bench/bench_recorder.py).
"""
from __future__ import annotations

import importlib
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from type_description_interfaces.srv import GetTypeDescription

from wmr_bringup.bag_writer import COMPRESSIONS, BagWriter, parse_custom_data, qos_profile
from wmr_bringup.message_definitions import DefinitionNotFoundError, definition_from_share, definition_from_type_sources
from wmr_common import diagnostics
from wmr_common.cdr_messages import header_stamp_from_cdr
from wmr_common.node_runtime import clock_reader, run_nodes
from wmr_common.parameters import FLOAT, INT, STR, STR_LIST, Param, Schema
from wmr_common.ros_params import NodeParameters

# interfaces.md, "Topics": recorded when `topics` is empty (relative: they follow the namespace)
CONTRACT_TOPICS = ('trajectory', 'planned_path', 'odom', 'imu/data', 'ground_truth/odom', 'joint_states',
                   'cmd_wheel_effort', 'cmd_vel', 'controller/reference', 'controller/tracking_error',
                   'controller/state', 'estop', 'diagnostics', '/clock',
                   'odometry/filtered', 'localization/pose')   # interfaces.md "State estimation"
FULL_CHECK_PERIOD_S = 1.0         # wall period of checking the QoS of a recorded topic's publishers when their number stays
TYPE_DESCRIPTION_TIMEOUT_S = 5.0   # wall wait for a publisher's ~/get_type_description before asking again
PARAMETERS = Schema('recorder', (
    Param('output', STR, '', 'bag folder to create (required; must not exist, or be an empty folder)'),
    Param('topics', STR_LIST, (), "topics to record, relative names resolved in the node's namespace; empty: every "
          'contract topic that has a publisher'),
    Param('custom_data', STR_LIST, (), 'the run description, "key=value" strings (the value may contain =), stored '
          "as the bag's custom_data"),
    Param('compression', STR, 'zstd', 'MCAP chunk compression', choices=tuple(COMPRESSIONS)),
    Param('max_file_size_bytes', INT, 0, 'start a new file at this size; 0: never', 'B', ge=0, le=2**63 - 1),
    Param('max_file_duration_s', FLOAT, 0.0, "start a new file once a message's log time is this far past the file's first; 0: never", 's', ge=0,
          le=7 * 24 * 3600.0),
    Param('subscription_depth', INT, 1000, "queue depth of each subscription: absorbs the VM's stalls (toolchain.md §4)", ge=1, le=1_000_000),
    Param('discovery_period_s', FLOAT, 0.5, 'wall period of looking for topics with new publishers', 's', gt=0,
          le=60.0),
    Param('flush_period_s', FLOAT, 1.0, 'wall period of checkpoints, bounding what a SIGKILL loses', 's', gt=0,
          le=60.0),
    Param('diagnostics_period_s', FLOAT, 1.0, 'wall period of the diagnostics status', 's', gt=0, le=60.0),
), checks=(lambda values: parse_custom_data(values['custom_data']),))
"""The recorder's parameters (docs/recording.md): all fixed while it records."""


def _refuse_change(changes: dict, starting: bool) -> None:
    if not starting:
        raise ValueError(f'{", ".join(changes)}: the recorder\'s parameters are fixed while it records')


def offered_qos(profile: QoSProfile) -> dict:
    """A publisher's QoS (as get_publishers_info_by_topic reports it) in the rosbag2 v9 layout."""
    return qos_profile(
        reliability=profile.reliability.name.lower(), durability=profile.durability.name.lower(),
        history=profile.history.name.lower(), depth=profile.depth,
        deadline_ns=profile.deadline.nanoseconds, lifespan_ns=profile.lifespan.nanoseconds,
        liveliness=profile.liveliness.name.lower(),
        liveliness_lease_duration_ns=profile.liveliness_lease_duration.nanoseconds,
        avoid_ros_namespace_conventions=profile.avoid_ros_namespace_conventions)


def subscription_qos(offered: list[QoSProfile], depth: int) -> QoSProfile:
    """The request that matches every offer: reliable iff all are, transient_local iff all are."""
    reliable = all(p.reliability == ReliabilityPolicy.RELIABLE for p in offered)
    latched = all(p.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in offered)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


def accepts(requested: QoSProfile, offered: QoSProfile) -> bool:
    """Whether a subscription with `requested` QoS receives from a publisher offering `offered`."""
    if requested.reliability == ReliabilityPolicy.RELIABLE and offered.reliability != ReliabilityPolicy.RELIABLE:
        return False
    return not (requested.durability == DurabilityPolicy.TRANSIENT_LOCAL
                and offered.durability != DurabilityPolicy.TRANSIENT_LOCAL)


def message_class(type_name: str):
    """The Python class of `pkg/msg/Type` (its typesupport serves the raw subscription)."""
    package, _, short_name = type_name.split('/')
    try:
        return getattr(importlib.import_module(f'{package}.msg'), short_name)
    except (ImportError, AttributeError):
        raise DefinitionNotFoundError(f'message type {type_name} is not installed here') from None


def _topic_hash(infos) -> str:
    """The publishers' common RIHS01 type hash, '' when unknown or when they disagree."""
    hashes = {str(info.topic_type_hash) for info in infos}
    hashes.discard('INVALID')
    return hashes.pop() if len(hashes) == 1 else ''


class RecorderNode(Node):
    """Subscribes to the wanted topics as they appear and writes every message to one bag."""

    def __init__(self, **node_kwargs) -> None:
        super().__init__('recorder', **node_kwargs)
        self.parameters = NodeParameters(self, PARAMETERS, others=_refuse_change)
        p = self.parameters.values
        if not p['output']:
            raise ValueError('output: give the bag folder to create (-p output:=PATH)')
        self.wanted = self._resolve_topics(p['topics'] or list(CONTRACT_TOPICS))
        run_description = parse_custom_data(p['custom_data'])
        self.subscription_depth = p['subscription_depth']

        self.bag = BagWriter(p['output'], compression=p['compression'], max_file_size_bytes=p['max_file_size_bytes'],
                             max_file_duration_ns=round(p['max_file_duration_s'] * 1e9), custom_data=run_description)
        self.subscriptions_by_topic: dict[str, object] = {}
        self.recorded_types: dict[str, str] = {}       # topic -> the type it is recorded as
        self.last_message: dict[str, bytes] = {}       # topic -> the last message recorded (see last_stamp_ns)
        self._publisher_checks: dict[str, tuple[int, float]] = {}   # topic -> (publishers, wall time) of the last check
        self.problems: dict[str, str] = {}             # topic -> why it is not (fully) recorded
        self._pending_descriptions: dict[str, tuple[object, float]] = {}   # topic -> (future, wall start)
        self._description_clients: dict[str, object] = {}
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, 'diagnostics', QoSProfile(depth=10))
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(p['discovery_period_s'], self.discover, clock=steady)
        self.create_timer(p['flush_period_s'], self.bag.flush, clock=steady)
        self.create_timer(p['diagnostics_period_s'], self._publish_diagnostics, clock=steady)
        self.discover()

    # --- parameters ---------------------------------------------------------------------------

    def _resolve_topics(self, names: list[str]) -> list[str]:
        resolved = []
        for name in names:
            try:
                resolved.append(self.resolve_topic_name(name))
            except RuntimeError as error:   # rclpy's RCLError, with rcl's reason
                raise ValueError(f'topics: {name!r} is not a valid topic name ({error})') from None
        return list(dict.fromkeys(resolved))

    # --- discovery ----------------------------------------------------------------------------

    def discover(self) -> None:
        """Subscribe to every wanted topic that has publishers now; warn about publishers left out."""
        for topic in self.wanted:
            if topic in self.subscriptions_by_topic:
                self._check_new_publishers(topic)
            elif topic not in self._pending_descriptions or self._description_timed_out(topic):
                infos = self.get_publishers_info_by_topic(topic)
                if infos:
                    self._prepare(topic, infos)

    def _prepare(self, topic: str, infos) -> None:
        types = sorted({info.topic_type for info in infos})
        if len(types) > 1:
            self._problem(topic, f'publishers disagree on the type ({", ".join(types)}); not recorded')
            return
        type_name = types[0]
        try:
            message_class(type_name)
        except DefinitionNotFoundError as error:
            self._problem(topic, f'{error}; not recorded')
            return
        try:
            schema = definition_from_share(type_name)
        except DefinitionNotFoundError as error:
            self.get_logger().info(f'{topic}: {error}; asking {infos[0].node_name} for the type description')
            self._request_description(topic, type_name, infos)
            return
        self._subscribe(topic, type_name, schema, infos)

    def _request_description(self, topic: str, type_name: str, infos) -> None:
        """Ask the first publisher's node for the type sources (include_type_sources=True)."""
        info = infos[0]
        service = f'{info.node_namespace.rstrip("/")}/{info.node_name}/get_type_description'
        client = self._description_clients.get(service)
        if client is None:
            client = self._description_clients[service] = self.create_client(GetTypeDescription, service)
        request = GetTypeDescription.Request(type_name=type_name, type_hash=str(info.topic_type_hash),
                                             include_type_sources=True)
        future = client.call_async(request)
        self._pending_descriptions[topic] = (future, time.monotonic())
        future.add_done_callback(lambda done: self._on_description(topic, type_name, done))

    def _description_timed_out(self, topic: str) -> bool:
        """A request unanswered (or answered without a usable definition) this long is made again."""
        future, started = self._pending_descriptions[topic]
        if time.monotonic() - started < TYPE_DESCRIPTION_TIMEOUT_S:
            return False
        if not future.done():
            future.cancel()
            self._problem(topic, f'no answer from get_type_description in {TYPE_DESCRIPTION_TIMEOUT_S:g} s')
        return True

    def _on_description(self, topic: str, type_name: str, future) -> None:
        if self._pending_descriptions.get(topic, (None,))[0] is not future or future.cancelled():
            return
        response = future.result()
        try:
            if not response.successful:
                raise DefinitionNotFoundError(f'get_type_description failed: {response.failure_reason}')
            schema = definition_from_type_sources(
                type_name, [(s.type_name, s.encoding, s.raw_file_contents) for s in response.type_sources])
        except DefinitionNotFoundError as error:
            self._problem(topic, f'{error}; not recorded yet')
            return
        del self._pending_descriptions[topic]
        infos = self.get_publishers_info_by_topic(topic)
        if infos:
            self._subscribe(topic, type_name, schema, infos)

    def _subscribe(self, topic: str, type_name: str, schema: str, infos) -> None:
        offered = [info.qos_profile for info in infos]
        self.bag.add_topic(topic, type_name, schema, [offered_qos(p) for p in offered], _topic_hash(infos))
        qos = subscription_qos(offered, self.subscription_depth)
        if len({(p.reliability, p.durability) for p in offered}) > 1:
            self._problem(topic, f'publishers offer mixed QoS; subscribed {qos.reliability.name.lower()}, '
                                 f'{qos.durability.name.lower()} to reach all of them')
        # the clock read in ns without building a Time object (sim time too): 6 of the ~35 us a message costs here
        write, now_ns, last = self.bag.write, clock_reader(self.get_clock()), self.last_message

        def record(data: bytes) -> None:
            write(topic, now_ns(), data)
            last[topic] = data

        self.subscriptions_by_topic[topic] = self.create_subscription(
            message_class(type_name), topic, record, qos, raw=True)
        self.recorded_types[topic] = type_name
        self.get_logger().info(f'recording {topic} ({type_name}, {qos.reliability.name.lower()}, '
                               f'{qos.durability.name.lower()})')

    def _check_new_publishers(self, topic: str) -> None:
        # the publishers' details (a QoS object each) when their number changed, else once a second: at
        # a discovery period of 0.1 s (wmr run) fetching them every time was a tenth of a recorded run's CPU
        count, now = self.count_publishers(topic), time.monotonic()
        last = self._publisher_checks.get(topic)
        if last is not None and last[0] == count and now - last[1] < FULL_CHECK_PERIOD_S:
            return
        self._publisher_checks[topic] = (count, now)
        requested, recorded_type = self.subscriptions_by_topic[topic].qos_profile, self.recorded_types[topic]
        reasons = []   # one problem per topic: every publisher left out, said at once (no flip-flop in the log)
        for info in self.get_publishers_info_by_topic(topic):
            if info.topic_type != recorded_type:   # DDS matches no other type: nothing of it arrives
                reasons.append(f'publisher {info.node_name} publishes {info.topic_type}, the topic is recorded '
                               f'as {recorded_type}: its messages are not recorded')
            elif not accepts(requested, info.qos_profile):
                reasons.append(f'publisher {info.node_name} offers {info.qos_profile.reliability.name.lower()}, '
                               f'{info.qos_profile.durability.name.lower()}: incompatible with the '
                               'subscription, its messages are not recorded')
        if reasons:
            self._problem(topic, '; '.join(reasons))

    def _problem(self, topic: str, reason: str) -> None:
        if self.problems.get(topic) != reason:
            self.problems[topic] = reason
            self.get_logger().warning(f'{topic}: {reason}')

    def last_stamp_ns(self, topic: str) -> int | None:
        """The header stamp of the last message recorded on `topic` (a relative name resolves in the node's
        namespace; a message type that starts with a std_msgs/Header), None before the first or when it
        has none: a lockstep run waits on it for the last step's messages (wmr_bringup/runner.py)."""
        data = self.last_message.get(self.resolve_topic_name(topic))
        try:
            return None if data is None else header_stamp_from_cdr(data, topic)
        except ValueError:
            return None

    # --- status and shutdown ------------------------------------------------------------------

    def diagnostics_status(self) -> DiagnosticStatus:
        bag = self.bag
        values = {'output': str(bag.path), 'files': len(bag.relative_file_paths), 'messages': bag.message_count,
                  'bytes': bag.bytes_written(), 'topics_recorded': len(self.subscriptions_by_topic),
                  'topics_wanted': len(self.wanted)}
        values.update({f'messages {topic}': count for topic, count in bag.topic_message_counts().items()})
        values.update({f'problem {topic}': reason for topic, reason in self.problems.items()})
        level, message = DiagnosticStatus.OK, 'recording'
        if self.problems:
            level, message = DiagnosticStatus.WARN, f'{len(self.problems)} topics with problems'
        return diagnostics.status(level, 'recorder', message, 'wmr_bringup', values)

    def _publish_diagnostics(self) -> None:
        if self.bag.closed:
            return
        diagnostics.publish(self.diagnostics_pub, self.get_clock().now().to_msg(), self.diagnostics_status())

    def destroy_node(self) -> None:
        """Finish the bag (summary, metadata.yaml) before the node goes."""
        self.bag.close()
        super().destroy_node()


def main(args=None) -> None:
    sys.exit(run_nodes(lambda: [RecorderNode()], args))


if __name__ == '__main__':
    main()
