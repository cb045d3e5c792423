"""The `wmr` command: runs through the real graph, bags read back, analysis equal to the live metrics."""
import shutil
import subprocess
import sys

import pytest
import yaml
from rosbags.highlevel import AnyReader

from wmr_bringup.bag_analysis import analyze_bag
from wmr_bringup.bag_writer import BagWriter, qos_profile
from wmr_bringup.cli import longest_first, main
from wmr_bringup.message_definitions import definition_from_share
from wmr_bringup.runner import IN_PROCESS_SETTLE_S, RunOptions, graph_specs, run_tracking
from wmr_common.cdr_messages import header_stamp_from_cdr

pytestmark = pytest.mark.integration


@pytest.fixture(scope='module')
def recorded(tmp_path_factory):
    """An 8 s AFNNDSC run on the friction circle, in one process, recorded."""
    bag = tmp_path_factory.mktemp('runs') / 'afnndsc'
    result = run_tracking(RunOptions(controller='afnndsc', duration_s=8.0, record=bag), progress=lambda line: None)
    return result


def test_analyze_gives_the_live_metrics_of_the_run(recorded):
    analysis = analyze_bag(recorded.bag)
    assert len(recorded.run.t) == len(analysis.run.t) == 1601      # every 5 ms step of 8 s
    assert analysis.metrics == recorded.metrics                       # to the bit
    assert analysis.label == 'afnndsc' and analysis.measured_topic == 'ground_truth/odom' and not analysis.notes
    assert set(analysis.signals) >= {'t', 'c1_x', 'c2_v', 'phi_hat_v_m_s2'}


def test_the_bag_has_the_last_steps_messages(recorded):
    """The run stops once the recorder has step 8 s (and any the simulator made after it before it was
    halted) on every per-step topic (no fixed drain any more)."""
    last, counts = {}, {}
    with AnyReader([recorded.bag]) as reader:
        for connection, _, raw in reader.messages():
            counts[connection.topic] = counts.get(connection.topic, 0) + 1
            if connection.topic != '/controller/state' and connection.topic != '/clock':
                last[connection.topic] = max(last.get(connection.topic, 0), header_stamp_from_cdr(raw))
    end_ns = 8_000_000_000
    for topic in ('ground_truth/odom', 'joint_states', 'odom', 'cmd_wheel_effort'):
        assert last['/' + topic] >= end_ns, topic
    # the 20 Hz debug outputs: the last within the last 50 ms
    assert end_ns - 50_000_000 < last['/controller/reference'] <= end_ns
    assert last['/controller/tracking_error'] == last['/controller/reference']
    assert counts['/controller/state'] == counts['/controller/tracking_error']


def test_the_bag_opens_in_rosbags_and_describes_the_run(recorded):
    with AnyReader([recorded.bag]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        for connection, _, raw in reader.messages(connections=[c for c in reader.connections if c.topic == '/odom'][:1]):
            reader.deserialize(raw, connection.msgtype)
    assert counts['/odom'] >= 1601 and counts['/cmd_wheel_effort'] >= 1601 and counts['/trajectory'] == 1
    custom = yaml.safe_load((recorded.bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']['custom_data']
    assert custom['algorithm'] == 'afnndsc' and custom['gain_set'] == 'robust' and custom['scenario'] == 'friction'
    assert custom['trajectory'] == 'circle' and custom['seed'] == '11' and custom['control_period_s'] == '0.005'
    assert custom['package_version'] and '"c1": [11.0, 11.0, 11.0]' in custom['gains']


def test_a_killed_recording_is_analysed_up_to_its_last_chunk_and_the_loss_reported(recorded, tmp_path, capfd):
    """What SIGKILL leaves: an .mcap without summary, cut inside a chunk, and no final metadata."""
    bag = tmp_path / 'killed'
    shutil.copytree(recorded.bag, bag)
    mcap_file = next(bag.glob('*.mcap'))
    data = mcap_file.read_bytes()
    mcap_file.write_bytes(data[:len(data) * 6 // 10])
    (bag / 'metadata.yaml').unlink()
    assert main(['analyze', str(bag)]) == 0
    out = capfd.readouterr().out
    assert 'bag truncated' in out and 'bytes at the end unreadable' in out
    analysis = analyze_bag(bag)
    assert 100 < len(analysis.run.t) < 1601
    assert analysis.report.lost_bytes > 0


def test_one_process_per_node_runs_the_same_graph(tmp_path):
    result = run_tracking(RunOptions(controller='dsc', duration_s=3.0, processes=True, record=tmp_path / 'dsc'),
                          progress=lambda line: None)
    assert len(result.run.t) == 601
    assert result.metrics == analyze_bag(tmp_path / 'dsc').metrics
    same_in_one_process = run_tracking(RunOptions(controller='dsc', duration_s=3.0), progress=lambda line: None)
    assert result.metrics.max_e_x_m == pytest.approx(same_in_one_process.metrics.max_e_x_m, rel=1e-9)


def test_compare_prints_the_table_beside_the_papers_and_writes_plots(tmp_path, capfd):
    assert main(['compare', '--duration', '3', '--output', str(tmp_path)]) == 0
    out = capfd.readouterr().out
    assert 'paper x / y / angle' in out and '0.145 / 0.168 / 0.00652' in out
    assert 'metrics from the bags equal the live metrics' in out
    for name in ('comparison.png', 'afnndsc-plots/path.png', 'afnndsc-plots/phi_hat.png', 'dsc-plots/errors.png'):
        assert (tmp_path / name).stat().st_size > 10_000, name


def test_sweep_prints_the_spread_writes_plots_and_resumes(tmp_path, capfd):
    argv = ['sweep', '--duration', '2', '--seeds', '3', '--scenarios', 'nominal,noise_hi', '--controllers', 'dsc,afdsc',
            '--jobs', '2', '--output', str(tmp_path)]
    assert main(argv) == 0
    out = capfd.readouterr().out
    assert '8 cases' in out and 'x real time' in out                    # 2 nominal (one seed) + 2 x 3 noise_hi
    rows = [line.split() for line in out.splitlines() if line.startswith('circle ')]
    assert [(r[1], r[2], r[3]) for r in rows] == [('nominal', 'dsc', '1'), ('nominal', 'afdsc', '1'),
                                                  ('noise_hi', 'dsc', '3'), ('noise_hi', 'afdsc', '3')]
    assert (tmp_path / 'sweep-circle-noise_hi.png').stat().st_size > 10_000
    assert len((tmp_path / 'summary.csv').read_text().splitlines()) == 5
    assert main(argv[:4] + ['4'] + argv[5:]) == 0                       # one more seed: only 2 new cases
    out = capfd.readouterr().out
    assert '8 cases were already in' in out and '2 cases,' in out


@pytest.mark.hang_bound_s(450)   # the run's own timeout: 300 s
def test_the_command_runs_as_a_console_script():
    result = subprocess.run([sys.executable, '-m', 'wmr_bringup.cli', 'run', '--duration', '2', '--controller', 'afdsc',
                             '--trajectory', 'lemniscate', '--scenario', 'nominal'],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert 'AFDSC' in result.stdout and '401 control steps' in result.stdout


@pytest.mark.parametrize('argv, message', [
    (['analyze', '/nonexistent/bag'], 'no bag at'),
    (['run', '--gains', 'paper'], 'loop gain'),
    (['run', '--record', '.'], 'is not empty'),
    (['run', '--duration', '1e308'], 'duration must be > 0 s and <= 2000 s'),   # OverflowError: a traceback
    (['run', '--rate', '1e308'], 'rate must be > 0 Hz and <= 5000 Hz'),            # ZeroDivisionError: a traceback
])
def test_user_errors_are_clear_messages_not_tracebacks(argv, message, capfd):
    assert main(argv) == 2
    err = capfd.readouterr().err
    assert err.startswith('wmr: error:') and message in err and 'Traceback' not in err


@pytest.mark.parametrize('waypoints, message', [
    ('[0.0, 0.0,\n', 'not a YAML file'),                                  # yaml's ParserError: a traceback
    ('[0.0, 0.0, 1.0e+300, 0.0]\n', 'more than 1e+06 m from the origin'),  # ZeroDivisionError: a traceback
    ('[0.0, 0.0, 1.0e-13, 0.0]\n', 'closer than 1e-06 m'),                 # IndexError: a traceback
], ids=['not YAML', 'huge', 'a 1e-13 m leg'])
def test_a_hostile_waypoint_file_is_a_clear_message(tmp_path, capfd, waypoints, message):
    path = tmp_path / 'waypoints.yaml'
    path.write_text('/**:\n  ros__parameters:\n    waypoints: ' + waypoints)
    assert main(['run', '--trajectory', str(path), '--duration', '0.5']) == 2
    err = capfd.readouterr().err
    assert err.startswith('wmr: error:') and message in err and 'Traceback' not in err, err


def test_a_bag_without_the_needed_topics_is_refused(tmp_path, capfd):
    with BagWriter(tmp_path / 'diagnostics_only') as writer:
        writer.add_topic('/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray',
                         definition_from_share('diagnostic_msgs/msg/DiagnosticArray'), [qos_profile()])
    assert main(['analyze', str(tmp_path / 'diagnostics_only')]) == 2
    err = capfd.readouterr().err
    assert 'has no ground_truth/odom or odom, controller/reference or trajectory, cmd_wheel_effort' in err


def test_a_contract_topic_recorded_with_another_type_is_ignored_and_said(tmp_path, capfd):
    """A String on `odom` (a recorder records a topic as its first publishers' type) was decoded as
    Odometry: AttributeError, a traceback."""
    from rclpy.serialization import serialize_message   # noqa: PLC0415
    from std_msgs.msg import String   # noqa: PLC0415
    with BagWriter(tmp_path / 'foreign') as writer:
        writer.add_topic('/odom', 'std_msgs/msg/String', definition_from_share('std_msgs/msg/String'), [qos_profile()])
        writer.write('/odom', 1, serialize_message(String(data='not odometry')))
    assert main(['analyze', str(tmp_path / 'foreign')]) == 2
    err = capfd.readouterr().err
    assert 'has no ground_truth/odom or odom' in err and 'Traceback' not in err, err
    assert '/odom is std_msgs/msg/String, not nav_msgs/msg/Odometry: ignored' in err, err


def test_bad_arguments_exit_non_zero_with_usage():
    for argv in (['run', '--controller', 'pid'], ['run', '--duration', '-3'], ['analyze', 'x', '--window', '5:2'], []):
        result = subprocess.run([sys.executable, '-m', 'wmr_bringup.cli', *argv], capture_output=True, text=True,
                                timeout=60)
        assert result.returncode == 2 and 'usage: wmr' in result.stderr and 'Traceback' not in result.stderr


def test_side_by_side_runs_start_longest_first():
    """compare/demo hand the robot-sensor runs (twice an ideal run's CPU) and the longer runs out first;
    runs of equal expected work keep their order."""
    runs = [RunOptions(controller='dsc', duration_s=60.0), RunOptions(controller='afdsc', duration_s=60.0),
            RunOptions(controller='dsc', duration_s=60.0, sensors='robot'), RunOptions(duration_s=90.0),
            RunOptions(controller='afdsc', duration_s=60.0, sensors='robot')]
    assert longest_first(runs) == [2, 4, 3, 0, 1]


def test_only_a_one_process_run_shortens_the_simulators_discovery_settle():
    """In one process the nodes match as they are created: sim_stub waits IN_PROCESS_SETTLE_S before step 0;
    with a process per node it keeps its own default (docs/simulator.md, "Speed")."""
    def settle(options):
        (sim,) = [spec for spec in graph_specs(options, 10.0, None) if spec.module == 'wmr_sim_stub.sim_node']
        return sim.parameters.get('discovery_settle_s')

    assert settle(RunOptions()) == IN_PROCESS_SETTLE_S
    assert settle(RunOptions(processes=True)) is None
