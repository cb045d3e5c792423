"""The robot's graph against mock hardware with every process held to 1/k of a core (a Jetson Nano budget).

Issue target, k = 4 without the recorder: no missed control step, command age at the board p99 < 10 ms.
docs/controllers.md §13 expects Python on the Nano's Cortex-A57 to run 3-5x slower than on this x86 machine, so
each process gets a CPU quota of 1/k of one core (k = 4 by default): a cgroup of its own, with the
cgroup v2 `cpu.max` or, where the cpu controller is on cgroup v1, `cpu.cfs_quota_us`/`cpu.cfs_period_us`.
The quota period is short (--period-us, default 5 ms, one control period; the kernel's smallest
quota is 1 ms) so that a process is slowed evenly, as on a slower core, instead of running at full
speed and then stalling for most of the default 100 ms period. Needs root; when
neither interface is writable the bench says why and stops.

Graph (one process each, as on the robot; docs/robot.md §6):
  mock_board --log-commands --imu-link (the STM32 and the robot's physics behind a pty, TELEMETRY 500 Hz,
  and the HWT901B sensing the same plant on a second pty, 100 Hz, as mock_hardware.launch.py runs it;
  no quota: the board, the sensor and the physics are not the Nano's to run, and at 1/k of a core the
  quota throttled it in 88-100 % of the periods, delaying the telemetry the loop steps on),
  hw_bridge, imu_driver on that emulated HWT901B,
  state_estimator (when the package has it: wmr_control.estimator_node; then the controller tracks its
  `odometry/filtered` and it takes the IMU), trajectory_publisher (the circle), controller (timer
  trigger, 200 Hz, AFNNDSC, robust gains; behind the estimator as tracking.launch.py sets it: no IMU
  of its own, slip from the estimate), and with --record the recorder (every contract topic).
  --one-process: state_estimator and controller as one process (estimator_controller, one executor,
  one quota of 1/k for both: what one_process:=true starts).
Without the estimator the imu_driver publishes to `imu_emulated/data`, which nothing consumes, and the
controller (slip_source none, as in mock_hardware.launch.py) takes ω from the odometry; the driver's own
CPU is what is measured. (Until the controllers' wheel-speed bound, docs/controllers.md §4.3, the bench
used a static IMU in its own process: with the plant-driven one the capture from the circle's centre
lost the robot, docs/robot.md §6.)

Printed after --duration-s (default 60) of tracking: CPU per process (% of one core, and how often
its quota throttled it), the control loop's step period p50/p99/max and missed steps (from the
command stamps), the command age when the board decodes it p50/p99 (stamp to `mock_board
--log-commands`, both clocks of this host; matched by torque value, so only for commands of a torque
sent once: zero and saturated torques repeat), the odometry age (stamp to arrival here, this process
unconfined), and the last diagnostics message of every node (why a controller gives zero torque).
Compare k = 1 (no real limit) in the same session for a baseline. The graph takes precedence over the
machine's other work (--weight, default 40 nice-0 processes' weight per process), as on a Nano that runs
only it; the quota still holds each process to 1/k of a core. The ROS domain (ROS_DOMAIN_ID, else a free
one) is held under wmr_common/ros_domain.py's lock, so that no `wmr run` or test suite joins the graph.

--trace finds where the missed steps come from: every node runs under bench/gc_trace.py (each cyclic-GC
collection with its CLOCK_MONOTONIC start and length), the quota's throttled time of every process is
sampled every 10 ms, and each gap in the controller's steps is printed with what happened around it
(the GC pauses and throttling of each process, the `odometry/filtered` gap). It also prints the timer's
lateness (a step's stamp after its slot of the 200 Hz grid) and the GC pauses per process.

    sudo .venv/bin/python bench/bench_nano_budget.py [--k 4] [--record] [--one-process] [--duration-s 60] [--trace]
        [--weight 40]
"""
from __future__ import annotations

import argparse
import importlib.util
import os
import re
import signal
import struct
import subprocess
import sys
import tempfile
import time
from collections import deque
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / 'bench'))
os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')

import rclpy  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.qos import QoSProfile  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from cpu_usage import CpuMeter  # noqa: E402
from wmr_common.cdr_messages import joint_state_from_cdr, odometry_from_cdr  # noqa: E402
from wmr_common.node_runtime import clock_reader, make_executor  # noqa: E402
from wmr_common.ros_domain import claim_domain  # noqa: E402
from wmr_common.ros_time import ns_from_stamp  # noqa: E402

CONTROL_HZ = 200.0
TELEMETRY_HZ = 500
IMU_HZ = 100.0
START_TIMEOUT_S = 60.0
THROTTLE_SAMPLE_S = 0.01   # --trace: how often the quota's throttled time is read
COMMAND_LINE = re.compile(r'command WheelTorqueCommand\(left_nm=([^,]+),.* monotonic ([0-9.]+)')
HAS_ESTIMATOR = importlib.util.find_spec('wmr_control.estimator_node') is not None


# --- CPU quotas -------------------------------------------------------------------------------------

class CpuQuota:
    """One cgroup per process with a CPU quota, on cgroup v2 (cpu.max) or v1 (cpu.cfs_*)."""

    # per version: the file of a group's CPU weight, its default (a nice-0 process's) and its maximum
    WEIGHT = {1: ('cpu.shares', 1024, 262144), 2: ('cpu.weight', 100, 10000)}

    def __init__(self, root: Path, version: int) -> None:
        self.root, self.version = root, version
        self.groups: list[Path] = []
        self.weight_per_process = 1.0   # in nice-0 processes, for the parent group (see confine)

    @staticmethod
    def find() -> CpuQuota:
        """The writable cpu controller, or SystemExit with what was tried."""
        tried = []
        for mount in Path('/proc/mounts').read_text().splitlines():
            device, path, kind, options = mount.split()[:4]
            if kind == 'cgroup2' and 'cpu' in (Path(path) / 'cgroup.controllers').read_text().split():
                root = Path(path) / f'wmr_nano_{os.getpid()}'
                try:
                    (Path(path) / 'cgroup.subtree_control').write_text('+cpu')
                    root.mkdir()
                    (root / 'cgroup.subtree_control').write_text('+cpu')
                    return CpuQuota(root, 2)
                except OSError as error:
                    tried.append(f'cgroup v2 at {path}: {error}')
            elif kind == 'cgroup' and 'cpu' in options.split(','):
                root = Path(path) / f'wmr_nano_{os.getpid()}'
                try:
                    root.mkdir()
                    return CpuQuota(root, 1)
                except OSError as error:
                    tried.append(f'cgroup v1 cpu at {path}: {error}')
        raise SystemExit('no writable cgroup cpu controller, so no CPU quota can be set: '
                         + ('; '.join(tried) or 'neither a cgroup v2 mount with the cpu controller nor a v1 cpu mount')
                         + '. Run as root on a host (or a container with a writable /sys/fs/cgroup).')

    def confine(self, name: str, pid: int, quota_us: int | None, period_us: int) -> Path:
        """A group of its own for `pid`, with at most quota_us of CPU per period_us (None: no quota)."""
        group = self.root / name
        group.mkdir()
        if quota_us is None:
            pass
        elif self.version == 2:
            (group / 'cpu.max').write_text(f'{quota_us} {period_us}')
        else:
            (group / 'cpu.cfs_period_us').write_text(str(period_us))
            (group / 'cpu.cfs_quota_us').write_text(str(quota_us))
        (group / 'cgroup.procs').write_text(str(pid))
        self.groups.append(group)
        # The parent group competes with the machine's other processes as ONE entity of the default
        # weight: left so, all the graph's processes together would weigh as much as one process of
        # another program. Weighed per process (weight_per_process 1), each weighs as it would without
        # the cgroups; more gives the graph precedence over the machine's other work (the kernel's
        # maximum caps it).
        name, default, maximum = self.WEIGHT[self.version]
        weight = min(maximum, round(default * self.weight_per_process * len(self.groups)))
        (self.root / name).write_text(str(weight))
        return group

    def throttled(self, group: Path) -> tuple[int, int]:
        """(periods, periods throttled) so far."""
        stat = dict(line.split() for line in (group / 'cpu.stat').read_text().splitlines())
        return int(stat['nr_periods']), int(stat['nr_throttled'])

    def throttled_s(self, group: Path) -> float:
        """Time the quota has held the group back so far [s]."""
        stat = dict(line.split() for line in (group / 'cpu.stat').read_text().splitlines())
        return int(stat['throttled_usec']) / 1e6 if 'throttled_usec' in stat else int(stat['throttled_time']) / 1e9

    def remove(self) -> None:
        (self.root.parent / 'cgroup.procs').write_text(str(os.getpid()))   # out of its group (see run)
        for group in reversed(self.groups):
            for _ in range(50):
                try:
                    group.rmdir()
                    break
                except OSError:
                    time.sleep(0.1)   # its processes are still exiting
        try:
            self.root.rmdir()
        except OSError:
            pass


# --- the observer -----------------------------------------------------------------------------------

class Observer(Node):
    """Records the command stamps and odometry ages; unconfined (this process). Commands and odometry are
    taken raw and only the fields used are decoded (wmr_common/cdr_messages.py): the observer is no part
    of the robot, and what it spends competes with the graph for the machine's cores."""

    def __init__(self, context, odom_topic: str) -> None:
        super().__init__('nano_budget_observer', context=context)
        self.commands: list[tuple[int, float]] = []   # (stamp ns, left torque)
        self.odom_age_ms: list[float] = []
        self.odom_stamps_ns: list[int] = []
        self.recording = False
        self.statuses: dict[str, tuple[int, str]] = {}   # the latest diagnostics (level, message) per status name
        self.controller_steps: list[tuple[int, int]] = []   # (stamp ns, its `steps` counter) of its diagnostics
        self._now_ns = clock_reader(self.get_clock())
        self.create_subscription(JointState, 'cmd_wheel_effort', self._on_command, QoSProfile(depth=1000), raw=True)
        self.create_subscription(DiagnosticArray, 'diagnostics', self._on_diagnostics, QoSProfile(depth=100))
        self.create_subscription(Odometry, odom_topic, self._on_odom, QoSProfile(depth=1000), raw=True)

    def _on_command(self, serialized: bytes) -> None:
        if not self.recording:
            return
        command = joint_state_from_cdr(serialized)
        if len(command.effort) == 2:
            self.commands.append((command.stamp_ns, command.effort[0]))

    def _on_diagnostics(self, msg) -> None:
        for status in msg.status:
            if self.recording and status.name == 'controller':
                steps = next((kv.value for kv in status.values if kv.key == 'steps'), None)
                if steps is not None:
                    self.controller_steps.append((ns_from_stamp(msg.header.stamp), int(steps)))
            self.statuses[status.name] = (int.from_bytes(status.level, 'little') if isinstance(status.level, bytes)
                                          else int(status.level), status.message)

    def _on_odom(self, serialized: bytes) -> None:
        if self.recording:
            stamp_ns = odometry_from_cdr(serialized).stamp_ns
            self.odom_stamps_ns.append(stamp_ns)
            self.odom_age_ms.append((self._now_ns() - stamp_ns) / 1e6)


def percentile(values: list[float], fraction: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(fraction * len(ordered)))] if ordered else float('nan')


def float32_key(value: float) -> bytes:
    return struct.pack('<f', value)


# --- the run ----------------------------------------------------------------------------------------

def node_command(module: str, *ros_args: str) -> list[str]:
    return [sys.executable, '-m', module, '--ros-args', *ros_args]


def gc_traced(command: list[str], gc_log: Path) -> list[str]:
    """`python -m module ...` run under bench/gc_trace.py, which writes its collections to `gc_log`."""
    assert command[1] == '-m'
    return [command[0], str(REPO / 'bench' / 'gc_trace.py'), str(gc_log), *command[2:]]


def graph(folder: Path, board: str, imu: str, record: bool, one_process: bool) -> dict[str, list[str]]:
    """The processes after mock_board, by name."""
    p = lambda name, value: ['-p', f'{name}:={value}']  # noqa: E731
    imu_topic = 'imu/data' if HAS_ESTIMATOR else 'imu_emulated/data'
    processes = {
        'hw_bridge': node_command('wmr_hw_bridge.bridge_node', *p('device', board), *p('telemetry_hz', TELEMETRY_HZ)),
        'imu_driver': node_command('wmr_hw_bridge.imu_node', *p('device', imu), *p('scan_bauds', '[115200]'),
                                   *p('output_rate_hz', IMU_HZ), '-r', f'imu/data:={imu_topic}'),
    }
    # behind the estimator as tracking.launch.py wires it (estimator_controller fixes these itself)
    behind_estimator = ['-r', 'odom:=odometry/filtered', *p('use_imu', 'false'), *p('slip_source', 'odom')]
    if HAS_ESTIMATOR and not one_process:
        processes['state_estimator'] = node_command('wmr_control.estimator_node')
    # 120 s of circle (12,001 points): a 600 s one is a 9 MB message that a throttled controller takes
    # seconds to decode
    processes['trajectory_publisher'] = node_command('wmr_control.trajectory_node', *p('duration_s', 120.0))
    control = (*p('trigger', 'timer'), *p('rate_hz', CONTROL_HZ))
    if one_process:
        processes['estimator_controller'] = node_command('wmr_control.estimator_controller', *control)
    else:
        processes['controller'] = node_command('wmr_control.controller_node', *control,
                                               *(behind_estimator if HAS_ESTIMATOR else p('slip_source', 'none')))
    if record:
        processes['recorder'] = node_command('wmr_bringup.recorder_node', *p('output', folder / 'bag'))
    return processes


def run(args) -> None:
    # the domain held under its lock (wmr_common/ros_domain.py) for the whole run: a `wmr run`, `make test`
    # or another bench that takes a free domain then never joins this graph
    explicit = os.environ.get('ROS_DOMAIN_ID')
    domain = claim_domain(int(explicit) if explicit else None, wait_s=120.0)
    os.environ['ROS_DOMAIN_ID'] = str(domain.domain_id)
    quota = CpuQuota.find()
    quota.weight_per_process = args.weight
    quota_us = round(args.period_us / args.k)
    folder = Path(tempfile.mkdtemp(prefix='wmr_nano_'))
    board_log = folder / 'board.log'
    traced = (lambda command, name: gc_traced(command, folder / f'gc_{name}.tsv')) if args.trace \
        else (lambda command, name: command)
    children: dict[str, subprocess.Popen] = {}
    groups: dict[str, Path] = {}
    context = Context()
    rclpy.init(context=context, args=[])
    executor = make_executor(context)
    observer = Observer(context, 'odometry/filtered' if HAS_ESTIMATOR else 'odom')
    executor.add_node(observer)
    imu_path = folder / 'usb-1a86_USB_Serial-if00-port0'
    try:
        # this process (the observer) weighs like the graph's processes, without a quota
        quota.confine('bench', os.getpid(), None, args.period_us)
        board_path = folder / 'usb-wmr_motor_board-if00'
        with open(board_log, 'w') as log:
            board = [sys.executable, '-m', 'wmr_sim_stub.mock_board', '--link', str(board_path), '--scenario',
                     'friction', '--telemetry-hz', str(TELEMETRY_HZ), '--log-commands',
                     '--imu-link', str(imu_path), '--imu-rate-hz', str(IMU_HZ)]
            children['mock_board'] = subprocess.Popen(traced(board, 'mock_board'), stdout=log, text=True)
        # the STM32, the HWT901B and the physics: not the Nano's processes, so no quota (weighed like them)
        groups['mock_board'] = quota.confine('mock_board', children['mock_board'].pid, None, args.period_us)
        for name, command in graph(folder, str(board_path), str(imu_path), args.record, args.one_process).items():
            children[name] = subprocess.Popen(traced(command, name), stdout=subprocess.DEVNULL,
                                              stderr=subprocess.STDOUT)
            groups[name] = quota.confine(name, children[name].pid, quota_us, args.period_us)
        print(f'ROS domain {domain.domain_id} (held); k = {args.k}: every process but mock_board at most {quota_us} µs per {args.period_us} µs '
              f'({100 / args.k:.0f} % of a core, cgroup v{quota.version}); state_estimator '
              f'{"included" if HAS_ESTIMATOR else "not in this package yet (left out)"}'
              f'{" (in one process with the controller)" if args.one_process else ""}; recorder '
              f'{"on" if args.record else "off"}; load average {os.getloadavg()[0]:.1f}', flush=True)
        deadline = time.monotonic() + START_TIMEOUT_S
        observer.recording = True
        while sum(left != 0.0 for _, left in observer.commands[-600:]) < CONTROL_HZ * 2:   # tracking: start-up is over
            executor.spin_once(timeout_sec=0.05)
            failed = [n for n, c in children.items() if c.poll() is not None]
            if failed or time.monotonic() > deadline:
                raise SystemExit(f'the graph did not come up (exited: {failed or "none"}; '
                                 f'{len(observer.commands)} commands seen)')
        observer.commands.clear()
        observer.odom_age_ms.clear()
        observer.odom_stamps_ns.clear()
        observer.controller_steps.clear()
        meter = CpuMeter({name: child.pid for name, child in children.items()})
        throttle0 = {name: quota.throttled(group) for name, group in groups.items()}
        start = time.monotonic()
        meter.start(start)
        own_start = os.times()   # this process: the observer
        # with --trace: (monotonic s, throttled s per group, run-queue wait s of each main thread)
        throttle_samples: list[tuple[float, list[float], list[float]]] = []
        sampled = 0.0
        while (now := time.monotonic()) - start < args.duration_s:
            if args.trace and now - sampled >= THROTTLE_SAMPLE_S:
                sampled = now
                throttle_samples.append((now, [quota.throttled_s(group) for group in groups.values()],
                                         [run_delay_s(child.pid) for child in children.values()]))
            executor.spin_once(timeout_sec=THROTTLE_SAMPLE_S if args.trace else 0.05)
        share = meter.share(time.monotonic())
        own = os.times()
        own_share = 100 * (own.user + own.system - own_start.user - own_start.system) / (own.elapsed - own_start.elapsed)
        throttle = {name: tuple(b - a for a, b in zip(throttle0[name], quota.throttled(group)))
                    for name, group in groups.items()}
        observer.recording = False
        wall_minus_monotonic_ns = time.time_ns() - time.monotonic_ns()
    finally:
        for child in reversed(list(children.values())):
            if child.poll() is None:
                child.send_signal(signal.SIGINT)
        for child in children.values():
            try:
                child.wait(timeout=20)
            except subprocess.TimeoutExpired:
                child.kill()
        executor.remove_node(observer)
        observer.destroy_node()
        executor.shutdown()
        rclpy.shutdown(context=context)
        quota.remove()
    report(args, share, throttle, observer, board_log, wall_minus_monotonic_ns, start)
    print(f'this process (the observer; no quota, weighed like one of the graph\'s processes): '
          f'{own_share:.1f} % of a core, competing with the graph for the machine\'s cores')
    if args.trace:
        report_trace(observer, wall_minus_monotonic_ns, list(groups), throttle_samples,
                     {name: folder / f'gc_{name}.tsv' for name in children})


def report(args, share, throttle, observer, board_log: Path, wall_minus_monotonic_ns: int, start_s: float) -> None:
    print(f'{"process":<22} {"CPU % of a core":>16} {"throttled periods":>18}')
    for name, value in share.items():
        periods, throttled = throttle[name]
        print(f'{name:<22} {value:>16.1f} {100 * throttled / max(periods, 1):>17.1f}%')
    print(f'{"total":<22} {sum(share.values()):>16.1f}')
    stamps = [s for s, _ in observer.commands]
    period_ns = round(1e9 / CONTROL_HZ)
    steps_ms = [(b - a) / 1e6 for a, b in zip(stamps, stamps[1:])]
    missed = round((stamps[-1] - stamps[0]) / period_ns) + 1 - len(stamps)   # slots of the 200 Hz grid without a step
    expected = round(args.duration_s * CONTROL_HZ)
    print(f'control steps: {len(stamps)} in {args.duration_s:g} s (expected {expected}); step period p50 '
          f'{percentile(steps_ms, 0.5):.2f} ms, p99 {percentile(steps_ms, 0.99):.2f} ms, max {max(steps_ms):.2f} ms; '
          f'missed steps {missed}')
    counted = observer.controller_steps
    if len(counted) >= 2:
        # the controller's own count: a step published but not received here (a lagging observer) is no miss
        (first_ns, first_steps), (last_ns, last_steps) = counted[0], counted[-1]
        print(f'the controller\'s own step counter (its diagnostics): {last_steps - first_steps} steps in '
              f'{(last_ns - first_ns) / 1e9:.2f} s, {round((last_ns - first_ns) / period_ns) - (last_steps - first_steps)} '
              f'missed (±1); received here over that time: '
              f'{sum(1 for stamp in stamps if first_ns < stamp <= last_ns)}')
    sent: dict[bytes, deque] = {}   # torque (as the board decodes it) -> stamps, in order
    for stamp, left in observer.commands:
        if left != 0.0:   # zero torque (the bridge sends zeros of its own too) cannot be told apart
            sent.setdefault(float32_key(left), deque()).append(stamp)
    # only a torque sent once identifies its command: a repeated one (saturated at the limit) would pair
    # a command with a later copy whenever one is lost on the wire
    sent = {key: stamps for key, stamps in sent.items() if len(stamps) == 1}
    ages = []
    for line in board_log.read_text().splitlines():
        match = COMMAND_LINE.search(line)
        if match and float(match.group(2)) >= start_s:   # a command of the start-up is no match for one of the window
            stamps = sent.get(float32_key(float(match.group(1))))
            if stamps:
                stamp_monotonic_ns = stamps.popleft() - wall_minus_monotonic_ns
                ages.append(float(match.group(2)) * 1e3 - stamp_monotonic_ns / 1e6)
    zero = sum(1 for _, left in observer.commands if left == 0.0)
    print(f'command age at the board: p50 {percentile(ages, 0.5):.2f} ms, p99 {percentile(ages, 0.99):.2f} ms, '
          f'max {max(ages, default=float("nan")):.2f} ms over {len(ages)} commands matched (of those whose torque '
          f'was sent once; {sum(map(len, sent.values()))} of them not seen on the wire); {zero} commands were zero '
          f'torque (not matched)')
    odom = observer.odom_age_ms
    print(f'odometry age on arrival (unconfined observer): p50 {percentile(odom, 0.5):.2f} ms, '
          f'p99 {percentile(odom, 0.99):.2f} ms over {len(odom)} messages '
          f'({len(odom) / args.duration_s:.0f}/s)')
    levels = {0: 'OK', 1: 'WARN', 2: 'ERROR', 3: 'STALE'}
    print('last diagnostics: ' + '; '.join(f'{name} {levels.get(level, level)} {message!r}'
                                           for name, (level, message) in sorted(observer.statuses.items())))
    print(f'load average {os.getloadavg()[0]:.1f} at the end')


def run_delay_s(pid: int) -> float:
    """Time the process's main thread has waited runnable for a CPU so far [s] (/proc/<pid>/schedstat):
    the quota's throttling and the machine's other load both."""
    try:
        return int(Path(f'/proc/{pid}/schedstat').read_text().split()[1]) / 1e9
    except (OSError, IndexError, ValueError):
        return float('nan')


def read_gc_log(path: Path) -> list[tuple[float, float, int]]:
    """(start monotonic s, duration s, generation) of each collection bench/gc_trace.py recorded."""
    if not path.exists():
        return []
    return [(float(start), float(duration), int(generation))
            for start, duration, generation, _ in (line.split('\t') for line in path.read_text().splitlines())]


def grid_lateness_ns(stamps_ns: list[int], period_ns: int) -> list[int]:
    """How late each timer step came after its slot of the timer's grid (rcl keeps a timer on its grid,
    skipping the slots it is late for). The grid's phase is where most steps come (the fullest 1/100 of
    a period, less one such bin); a step up to 1/10 of a period before it is early, not a period late."""
    import numpy as np  # noqa: PLC0415
    bin_ns = period_ns // 100
    phases = np.asarray(stamps_ns, dtype=np.int64) % period_ns
    fullest = int(np.argmax(np.bincount(phases // bin_ns, minlength=100)))
    phase = (fullest - 1) * bin_ns
    early = period_ns // 10
    return [int(v) for v in (phases - phase + early) % period_ns - early]


def report_trace(observer, wall_minus_monotonic_ns: int, names: list[str], samples, gc_logs: dict[str, Path]) -> None:
    """Each gap in the control steps with what happened around it (--trace); GC pauses per process."""
    import bisect  # noqa: PLC0415
    period_ns = round(1e9 / CONTROL_HZ)
    stamps = [stamp for stamp, _ in observer.commands]
    lateness_ms = [ns / 1e6 for ns in grid_lateness_ns(stamps, period_ns)]
    print(f'timer lateness after its slot: p50 {percentile(lateness_ms, 0.5):.2f} ms, p99 '
          f'{percentile(lateness_ms, 0.99):.2f} ms, max {max(lateness_ms):.2f} ms (a step later than '
          f'{period_ns / 1e6:g} ms skips its slot)')
    collections = {name: read_gc_log(path) for name, path in gc_logs.items()}
    sample_times = [t for t, _, _ in samples]
    for name, events in collections.items():
        window = [(start, duration, generation) for start, duration, generation in events
                  if sample_times and sample_times[0] <= start <= sample_times[-1]]
        if window:
            longest = {g: max((d for _, d, gen in window if gen == g), default=0.0) * 1e3 for g in range(3)}
            print(f'GC {name:<21} {len(window):>5} collections in the window (gen 0/1/2: '
                  + '/'.join(str(sum(1 for _, _, gen in window if gen == g)) for g in range(3))
                  + f'), longest gen 0/1/2 {longest[0]:.2f}/{longest[1]:.2f}/{longest[2]:.2f} ms, total '
                  f'{sum(d for _, d, _ in window) * 1e3:.1f} ms')

    def delta(index: int, t0: float, t1: float, which: int) -> float:
        i0 = max(0, bisect.bisect_right(sample_times, t0) - 1)
        i1 = min(len(samples) - 1, bisect.bisect_left(sample_times, t1))
        return samples[i1][which][index] - samples[i0][which][index]

    odom = [s / 1e9 for s in observer.odom_stamps_ns]
    print('missed steps, each gap: start in the run, gap, slots missed, the late step\'s lateness; around the gap '
          '(from a period before it): quota throttling and run-queue wait (throttled + machine) per process [ms], '
          'GC pauses, the largest `odometry/filtered` stamp gap [ms]')
    first = stamps[0]
    slots = [(stamp - late_ms * 1e6 - first) / period_ns for stamp, late_ms in zip(stamps, lateness_ms)]
    for i, (a, b) in enumerate(zip(stamps, stamps[1:])):
        missed = round(slots[i + 1] - slots[i]) - 1
        if missed <= 0:
            continue
        t0 = (a - wall_minus_monotonic_ns) / 1e9 - period_ns / 1e9
        t1 = (b - wall_minus_monotonic_ns) / 1e9
        throttled = {name: 1e3 * delta(j, t0, t1, 1) for j, name in enumerate(names)}
        waited = {name: 1e3 * delta(j, t0, t1, 2) for j, name in enumerate(names)}
        pauses = [f'{name} gen{generation} {duration * 1e3:.1f}' for name, events in collections.items()
                  for start, duration, generation in events if start + duration >= t0 and start <= t1]
        w0, w1 = (a / 1e9) - period_ns / 1e9, b / 1e9
        inside = odom[bisect.bisect_left(odom, w0):bisect.bisect_right(odom, w1)]
        odom_gap = max((y - x for x, y in zip(inside, inside[1:])), default=float('nan')) * 1e3
        print(f'  t {(a - first) / 1e9:6.2f} s: gap {(b - a) / 1e6:6.1f} ms, {missed} missed, late '
              f'{lateness_ms[i + 1]:.1f} ms; throttled '
              + ' '.join(f'{name} {value:.1f}/{waited[name]:.1f}' for name, value in throttled.items()
                         if value >= 0.5 or waited[name] >= 0.5)
              + f'; GC {", ".join(pauses) or "none"}; odom gap {odom_gap:.1f}')


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--k', type=float, default=4.0, help='slow-down: each process gets 1/k of a core')
    parser.add_argument('--period-us', type=int, default=5000, help='cgroup quota period [µs] (quota >= 1000)')
    parser.add_argument('--duration-s', type=float, default=60.0)
    parser.add_argument('--record', action='store_true', help='with the recorder')
    parser.add_argument('--weight', type=float, default=40.0,
                        help="each process's CPU weight against the machine's other processes, in nice-0 processes: "
                             'the default gives the graph precedence, as on a Nano that runs only it; 1: as '
                             'ordinary processes (as without the cgroups)')
    parser.add_argument('--trace', action='store_true',
                        help='print what happened around each missed step (GC pauses, throttling; see above)')
    parser.add_argument('--one-process', action='store_true',
                        help='state_estimator and controller in one process (estimator_controller)')
    args = parser.parse_args()
    if not (args.k >= 1 and args.period_us / args.k >= 1000):
        parser.error('need k >= 1 and a quota period / k >= 1000 µs (the kernel\'s smallest quota)')
    if args.one_process and not HAS_ESTIMATOR:
        parser.error('--one-process needs wmr_control.estimator_controller (the package has no estimator)')
    run(args)


if __name__ == '__main__':
    main()
