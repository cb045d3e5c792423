"""One tracking run through the real ROS graph: sim_stub + trajectory_publisher + controller (+ recorder).

The graph runs in lockstep under sim time, in this process or one process per node; a RunMonitor in
this process follows it. In one process the monitor sees every step and gives the in-process metrics
(which `wmr analyze` reproduces from the bag). Across processes an observer that does not pace the
lockstep can fall behind and lose messages, so there the run is always recorded (into a scratch bag
when no --record is given) and the metrics come from the bag. Used by `wmr run`, `compare`, `demo`.

Each run takes a ROS domain of its own under a lock (wmr_common.ros_domain; `--domain-id` to choose
it), never the environment's ROS_DOMAIN_ID, which on a robot computer is the robot's (an automatic
choice also avoids that id): two runs, or a run and a robot, never share a graph. A run that nevertheless sees a node or a publisher it did not
start (another graph on a domain given with --domain-id) stops: `another ROS graph is using domain N`.
"""
from __future__ import annotations

import json
import subprocess
import tempfile
import time
from collections import Counter
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import TYPE_CHECKING, Callable

from wmr_bringup.experiment import NOISE_SEEDS, check_rate_and_duration, reference, start_pose, steady_window
from wmr_bringup.metrics import EstimatorErrors, Metrics, Run, compute_metrics, estimator_errors
from wmr_common.ros_time import NS_PER_S
from wmr_control.gains import gain_set
from wmr_control.model import load_robot_params
from wmr_control.tracking import ALGORITHMS, ControllerConfig
from wmr_control.trajectories import TRAJECTORY_NAMES, takes_duration
from wmr_sim_stub.plant import scenario_by_name
from wmr_sim_stub.sensors import RobotSensorConfig, lockstep_fix_hold_s

if TYPE_CHECKING:
    from wmr_bringup.graph import NodeSpec

# rclpy, the graph, the monitor and the bag analysis are imported where a run starts, not with RunOptions: the
# parent of side-by-side runs (`wmr demo`) builds its runs' options before its workers start, and these
# imports were 0.25-0.3 s of CPU there with the second core idle (docs/simulator.md "Fifth round")

SENSOR_MODELS = ('ideal', 'robot')
CALIBRATION_S = 1.0          # robot sensors: the robot rests this long before the reference starts
# the node name each module's node takes (its class passes it to rclpy's Node)
NODE_NAMES = {'wmr_control.trajectory_node': 'trajectory_publisher', 'wmr_control.controller_node': 'controller',
              'wmr_sim_stub.sim_node': 'sim_stub', 'wmr_bringup.recorder_node': 'recorder',
              'wmr_control.estimator_node': 'state_estimator'}
STALL_TIMEOUT_S = 20.0       # wall time without a new control step before a run is abandoned
RUN_DEBUG_RATE_HZ = 20.0     # the controller's debug outputs in a run (docs/controller.md, "Debug outputs")
DRAIN_S = 1.0                # wall time the graph keeps running after the last step, before it stops
# in one process the nodes share one DDS participant and match as they are created: step 0 waits this long
# (not sim_stub's default 0.3 s, 7 % of a 40 s run's wall time at 9x) once the simulator sees the graph up
IN_PROCESS_SETTLE_S = 0.02
# in one process the simulator stops at the last step and the rest of the graph (a recorder) only takes the
# messages already sent: the run waits until the recorder has the last step's messages on these topics
# (each published at every step, with a header stamp), at most DRAIN_S
LAST_STEP_TOPICS = ('ground_truth/odom', 'joint_states', 'imu/data', 'odometry/filtered', 'odom', 'cmd_wheel_effort')


@dataclass(frozen=True)
class RunOptions:
    controller: str = 'afnndsc'
    trajectory: str = 'circle'            # a name of TRAJECTORY_NAMES or a waypoint YAML file
    scenario: str = 'friction'
    seed: int | None = None               # None: docs/controllers.md §10's seed for the trajectory (else 0)
    duration_s: float | None = None       # None: the trajectory's own duration
    rate_hz: float = 200.0
    gains: str = 'robust'
    record: Path | None = None            # bag folder to create
    processes: bool = False
    namespace: str = ''
    sensors: str = 'ideal'                # 'robot': sim_stub senses like the robot, state_estimator in between
    fixes: bool = True                    # robot sensors: 10 Hz localization/pose fixes
    domain_id: int | None = None          # None: a free domain, taken under a lock

    @property
    def start_delay_s(self) -> float:
        """Sim time at which the reference starts (robot sensors: after the standstill calibration)."""
        return CALIBRATION_S if self.sensors == 'robot' else 0.0

    def __post_init__(self) -> None:
        if self.sensors not in SENSOR_MODELS:
            raise ValueError(f'unknown sensors {self.sensors!r}; choose from {", ".join(SENSOR_MODELS)}')
        if self.controller not in ALGORITHMS:
            raise ValueError(f'unknown controller {self.controller!r}; choose from {", ".join(ALGORITHMS)}')
        scenario_by_name(self.scenario)
        if self.trajectory not in TRAJECTORY_NAMES and not Path(self.trajectory).is_file():
            raise ValueError(f'unknown trajectory {self.trajectory!r}: neither one of {", ".join(TRAJECTORY_NAMES)} '
                             f'nor a waypoint file')
        check_rate_and_duration(self.rate_hz, self.duration_s)   # (a 1e308 Hz rate: a zero period, a traceback)
        if self.seed is not None and (not isinstance(self.seed, int) or self.seed < 0):
            raise ValueError(f'seed must be an integer >= 0, got {self.seed!r}')
        # the controller refuses gains the rate cannot carry (docs/controllers.md §15) before anything starts
        ControllerConfig(algorithm=self.controller, gains=gain_set(self.gains), control_period_s=1.0 / self.rate_hz)
        if self.record is not None and Path(self.record).exists() and any(Path(self.record).iterdir()):
            raise ValueError(f'{self.record} exists and is not empty: give a new folder for the bag')

    @property
    def trajectory_name(self) -> str:
        return Path(self.trajectory).stem if self.trajectory not in TRAJECTORY_NAMES else self.trajectory

    def reference(self):
        return reference(self.trajectory, self.duration_s)

    @property
    def effective_seed(self) -> int:
        return self.seed if self.seed is not None else NOISE_SEEDS.get(self.trajectory, 0)

    def start_pose(self) -> tuple[float, float, float]:
        return start_pose(self.trajectory, self.duration_s)


@dataclass
class RunResult:
    options: RunOptions
    run: Run
    metrics: Metrics
    duration_s: float
    wall_s: float
    bag: Path | None
    description: dict = field(default_factory=dict)
    estimator: EstimatorErrors | None = None     # the state estimator's own error, when one ran


def git_revision() -> str:
    """The checkout's commit, or '' when not in one."""
    try:
        return subprocess.run(['git', 'rev-parse', 'HEAD'], capture_output=True, text=True, timeout=5,
                              cwd=Path(__file__).resolve().parent).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return ''


def run_description(options: RunOptions, duration_s: float) -> dict[str, str]:
    """What a bag's custom_data records about the run."""
    gains = gain_set(options.gains)
    try:
        version = metadata.version('wmr')
    except metadata.PackageNotFoundError:
        version = 'unknown'
    return {'algorithm': options.controller, 'gain_set': options.gains,
            'gains': json.dumps({k: v for k, v in vars(gains).items() if k != 'name'}),
            'trajectory': options.trajectory, 'scenario': options.scenario, 'seed': str(options.effective_seed),
            'control_period_s': repr(1.0 / options.rate_hz), 'duration_s': repr(duration_s),
            'initial_pose': json.dumps(list(options.start_pose())),
            'sensors': options.sensors, 'fixes': str(options.fixes and options.sensors == 'robot'),
            'package_version': version, 'git_revision': git_revision()}


def graph_specs(options: RunOptions, duration_s: float, bag: Path | None) -> list[NodeSpec]:
    """The nodes of a run, the simulator last; a recorder into `bag` when it is given."""
    from wmr_bringup.graph import NodeSpec  # noqa: PLC0415 (imports rclpy)

    sim_time = {'use_sim_time': True}
    # no planner joins a run's graph (it has a domain of its own): no plan and odometry subscriptions
    trajectory_params = {'trajectory': options.trajectory, 'plans': False, **sim_time}
    if takes_duration(options.trajectory):
        trajectory_params['duration_s'] = float(duration_s)
    robot_sensors = options.sensors == 'robot'
    if robot_sensors:
        trajectory_params['start_time_s'] = options.start_delay_s
    controller_params = {'algorithm': options.controller, 'gain_set': options.gains, 'rate_hz': float(options.rate_hz),
                         # the run monitor and `wmr analyze` rebuild every step's reference: 20 Hz of
                         # debug samples suffice
                         'debug_rate_hz': RUN_DEBUG_RATE_HZ, **sim_time}
    sim_params = {'scenario': options.scenario, 'seed': options.effective_seed, 'control_period_s': 1.0 / options.rate_hz,
                  **({} if options.processes else {'discovery_settle_s': IN_PROCESS_SETTLE_S}),
                  'initial_pose': [float(v) for v in options.start_pose()],
                  # the run monitor (this process) subscribes to ground truth: nothing starts before it follows
                  'wait_for_subscribers': ['ground_truth/odom']}
    specs = [NodeSpec('wmr_control.trajectory_node', 'TrajectoryPublisher', trajectory_params)]
    if robot_sensors:
        # the controller sees only the estimate (interfaces.md "State estimation")
        sensors = RobotSensorConfig(fix_rate_hz=RobotSensorConfig().fix_rate_hz if options.fixes else 0.0)
        sim_params.update({'sensor_model': 'robot', 'localization.rate_hz': sensors.fix_rate_hz})
        controller_params.update({'slip_source': 'odom', 'use_imu': False})
        specs.append(NodeSpec('wmr_control.estimator_node', 'StateEstimatorNode', {
            'estimator.fix_hold_s': lockstep_fix_hold_s(sensors, 1.0 / options.rate_hz), **sim_time}))
        specs.append(NodeSpec('wmr_control.controller_node', 'ControllerNode', controller_params,
                              remappings={'odom': 'odometry/filtered'}))
    else:
        specs.append(NodeSpec('wmr_control.controller_node', 'ControllerNode', controller_params))
    specs.append(NodeSpec('wmr_sim_stub.sim_node', 'SimStubNode', sim_params))
    if bag is not None:
        custom = [f'{k}={v}' for k, v in run_description(options, duration_s).items()]
        specs.insert(0, NodeSpec('wmr_bringup.recorder_node', 'RecorderNode', {
            'output': str(bag), 'custom_data': custom, 'discovery_period_s': 0.1, **sim_time}))
        # only the recorder subscribes to joint_states: step 0 waits until it records the simulator
        specs[-1].parameters['wait_for_subscribers'].append('joint_states')
    return specs


# topics of the run (relative to its namespace) with the number of publishers the run itself has on each
OWN_PUBLISHERS = {'trajectory': 1, 'cmd_wheel_effort': 1, 'odom': 1, 'joint_states': 1, 'controller/reference': 1}


def foreign_nodes(seen: list[tuple[str, str]], ours: list[tuple[str, str]]) -> list[str]:
    """Nodes of the graph (name, namespace) beyond the run's own, counting duplicates (another run's
    controller has the same name as ours)."""
    remaining = Counter(seen)
    remaining.subtract(Counter(ours))
    return sorted(f'{namespace.rstrip("/")}/{name}' for (name, namespace), count in remaining.items()
                  for _ in range(max(count, 0)))


def check_no_foreign_graph(monitor, our_nodes: list[tuple[str, str]], domain_id: int) -> None:
    """Raise if the domain holds a node or a publisher on the run's topics that the run did not start."""
    foreign = foreign_nodes(monitor.get_node_names_and_namespaces(), our_nodes)
    crowded = [topic for topic, count in OWN_PUBLISHERS.items() if monitor.count_publishers(topic) > count]
    if foreign or crowded:
        seen = ', '.join(foreign + [f'publishers on {t}' for t in crowded])
        raise RuntimeError(f'another ROS graph is using domain {domain_id} ({seen}); give a free one with '
                           f'--domain-id or leave it out')


def recorder_has_step(recorder, stamp_ns: int) -> bool:
    """Whether an in-process recorder has the messages of step stamp_ns on every LAST_STEP_TOPICS topic it
    records and the controller's debug outputs up to it: controller/reference within one debug period
    (RUN_DEBUG_RATE_HZ; the controller publishes them at the first step the period is over), tracking_error
    of the same step and as many controller/state (no stamp) as tracking_error. DDS delivers each topic's
    messages in order but not the topics in the order they were published."""
    recording = recorder.subscriptions_by_topic
    for topic in LAST_STEP_TOPICS:
        if recorder.resolve_topic_name(topic) in recording and (recorder.last_stamp_ns(topic) or -1) < stamp_ns:
            return False
    if recorder.resolve_topic_name('controller/reference') not in recording:
        return True
    reference_ns = recorder.last_stamp_ns('controller/reference')
    counts = recorder.bag.topic_message_counts()
    error, state = (recorder.resolve_topic_name(t) for t in ('controller/tracking_error', 'controller/state'))
    return (reference_ns is not None and reference_ns + round(NS_PER_S / RUN_DEBUG_RATE_HZ) > stamp_ns
            and (error not in recording or recorder.last_stamp_ns('controller/tracking_error') == reference_ns)
            and (state not in recording or counts.get(state) == counts.get(error)))


def run_tracking(options: RunOptions, progress: Callable[[str], None] = print, progress_period_s: float = 2.0) -> RunResult:
    """Run the graph to the end of the reference; raises RuntimeError if the graph stalls or a node dies."""
    import rclpy  # noqa: PLC0415
    from rclpy.context import Context  # noqa: PLC0415

    from wmr_bringup.bag_analysis import analyze_bag  # noqa: PLC0415
    from wmr_bringup.graph import InProcessGraph, ProcessGraph  # noqa: PLC0415
    from wmr_bringup.run_monitor import RunMonitor  # noqa: PLC0415
    from wmr_common.node_runtime import CallbackSlices, make_executor, spin  # noqa: PLC0415
    from wmr_common.ros_domain import claim_domain, environment_domain_id  # noqa: PLC0415

    duration_s = options.duration_s if options.duration_s is not None else options.reference().duration_s
    end_ns = round((duration_s + options.start_delay_s) * NS_PER_S)
    period_ns = round(NS_PER_S / options.rate_hz)
    end_ns -= end_ns % period_ns
    namespace = options.namespace or None
    domain = claim_domain(options.domain_id, avoid=environment_domain_id())
    context = Context()
    rclpy.init(context=context, args=[], domain_id=domain.domain_id)
    executor = make_executor(context)
    monitor = RunMonitor(context=context, namespace=namespace)
    executor.add_node(monitor)
    graph = None
    start = time.monotonic()
    scratch = tempfile.TemporaryDirectory(prefix='wmr-run-') if options.processes and options.record is None else None
    bag = Path(scratch.name) / 'bag' if scratch else options.record
    try:
        specs = graph_specs(options, duration_s, bag)
        *first, simulator = specs
        ours = [(monitor.get_name(), monitor.get_namespace())] + [
            (NODE_NAMES[spec.module], monitor.get_namespace()) for spec in specs]
        foreign_graph = lambda: check_no_foreign_graph(monitor, ours, domain.domain_id)  # noqa: E731
        foreign_graph()
        if options.processes:
            graph = ProcessGraph(first, namespace, log_dir=_log_dir(options) if options.record else None,
                                 domain_id=domain.domain_id)
        else:
            graph = InProcessGraph(first, executor, namespace)
        # The simulator comes last, once this monitor (and a recorder) follow the controller's outputs,
        # so that no step of the run goes unseen; it then waits for them on its own topics.
        listeners = 2 if bag is not None else 1
        # controller/reference: the debug samples that mark where each reference starts (docs/controller.md)
        following = lambda: all(monitor.count_publishers(t) > 0 and monitor.count_subscribers(t) >= listeners  # noqa: E731
                                for t in ('cmd_wheel_effort', 'controller/reference'))
        deadline = time.monotonic() + STALL_TIMEOUT_S
        spin(executor, until=lambda: following() or time.monotonic() > deadline, slice_s=0.05)
        if not following():
            raise RuntimeError(f'the controller did not come up within {STALL_TIMEOUT_S:.0f} s '
                               f'(nodes alive: {", ".join(graph.alive())})')
        foreign_graph()
        graph.start(simulator)
        next_report, last_step, last_count = time.monotonic() + progress_period_s, time.monotonic(), 0
        # in one process the monitor sees every step; another process may drop messages to it: any later step ends the run
        monitor.watch_for_end(end_ns, any_later=options.processes)
        done = monitor.end.done
        # the executor runs the graph's callbacks by itself in 50 ms slices, the last ended by the last step
        slices = CallbackSlices(monitor, 0.05)
        monitor.end.add_done_callback(lambda _: slices.end_slice())
        while not done():
            spin(executor, until=lambda: done() or time.monotonic() >= next_report, slices=slices)
            now = time.monotonic()
            count = len(monitor.command)
            if count != last_count:
                last_step, last_count = now, count
            elif now - last_step > STALL_TIMEOUT_S:
                raise RuntimeError(f'the graph made no control step for {STALL_TIMEOUT_S:.0f} s '
                                   f'(nodes alive: {", ".join(graph.alive())}; seen {len(monitor.measured)} '
                                   f'measurements, {count} commands)')
            if options.processes and graph.failed():
                raise RuntimeError(f'a node exited: {graph.failed()}')
            foreign_graph()
            if now >= next_report:
                next_report = now + progress_period_s
                if monitor.command:
                    t = max(monitor.command) / NS_PER_S
                    progress(f'  {options.controller}: t = {t:5.1f} / {duration_s:g} s sim  '
                             f'({t / (now - start):.1f}x real time)')
        wall = time.monotonic() - start
        if not options.processes:
            graph.halt(NODE_NAMES[simulator.module])
        # let a recorder receive the last step's messages too. In one process: those of the simulator's last
        # step and of the graph's answers to it; the simulator takes the command of end_ns queued before it
        # was halted and makes one step past it (as it did in the fixed 0.2 s drain before), so that is waited for
        drained = time.monotonic() + DRAIN_S
        if options.processes:
            recorded = lambda: False  # noqa: E731
        else:
            recorder = graph.node(NODE_NAMES['wmr_bringup.recorder_node'])
            sim = graph.node(NODE_NAMES[simulator.module])
            recorded = (lambda: True) if recorder is None else (  # noqa: E731 (nobody else to wait for)
                lambda: sim.stamp_ns > end_ns and recorder_has_step(recorder, sim.stamp_ns))
        spin(executor, until=lambda: recorded() or time.monotonic() >= drained, slice_s=0.05)
        if graph is not None:
            graph.stop()       # a recorder closes its bag here
            graph = None
        start_ns = round(options.start_delay_s * NS_PER_S)
        window = steady_window(duration_s)
        if options.processes:
            analysis = analyze_bag(bag, window)
            run, estimator = analysis.run, analysis.estimator
        else:
            run = monitor.run(start_ns=start_ns)
            estimator = (estimator_errors(monitor.measured, monitor.estimate, window, start_ns)
                         if monitor.estimate else None)
    finally:
        if graph is not None:
            graph.stop()
        executor.remove_node(monitor)
        monitor.destroy_node()
        executor.shutdown()
        rclpy.shutdown(context=context)
        domain.release()
        if scratch is not None:
            scratch.cleanup()
    metrics = compute_metrics(run, steady_window(duration_s), load_robot_params().torque_limit_nm)
    result = RunResult(options, run, metrics, duration_s, wall, options.record,
                       run_description(options, duration_s), estimator)
    if options.record is not None:
        (Path(options.record) / 'run.json').write_text(json.dumps(
            {'description': result.description, 'metrics': metrics.as_dict(),
             'estimator': vars(estimator) if estimator else None}, indent=2, default=str))
    return result


def _log_dir(options: RunOptions) -> Path:
    """Child processes' output goes beside the bag: <bag>-logs/<node>.log."""
    path = Path(options.record).parent / f'{Path(options.record).name}-logs'
    path.mkdir(parents=True, exist_ok=True)
    return path
