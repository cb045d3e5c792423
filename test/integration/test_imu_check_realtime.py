"""The estimator's IMU check (docs/estimation.md §3.12) in the real-time mock-hardware graph: from the
circle's centre (the launch's default start; the robot leaves it at full torque, its yaw rate changing
fastest, where the unsynchronised IMU lags the wheels most) a healthy IMU is never refused; a frozen
one (mock_board --imu-fault frozen) is refused soon after the robot turns.

DSC, not the launch's AFNNDSC: AFNNDSC loses the robot from the centre in real time (docs/robot.md §6);
DSC tracks. The processes and their allowances for a loaded machine are test_mock_hardware_graph.py's
(mock_graph_support); the estimator's diagnostics, recorded at 5 Hz, are what is asserted on."""
import math

import numpy as np
import pytest
from mock_graph_support import LOADED_MACHINE, estimator_diagnostics, run_mock_hardware_graph

from wmr_bringup.bag_analysis import analyze_bag

pytestmark = [pytest.mark.integration, pytest.mark.realtime, pytest.mark.slow]
RUN_S = 10.0                  # the capture from the centre is in the first 4 s
DIAGNOSTICS_PERIOD_S = 0.2
REFUSED_WITHIN_S = 2.0        # of the estimate's yaw rate passing TURNING_RAD_S (the check persists ~0.8 s)
TURNING_RAD_S = 0.3
ADDED = {**LOADED_MACHINE, 'controller': {**LOADED_MACHINE['controller'], 'algorithm': 'dsc'},
         'state_estimator': {**LOADED_MACHINE['state_estimator'], 'diagnostics_period_s': DIAGNOSTICS_PERIOD_S}}


def _run(prefix, standin, tmp_path_factory, name, board_args):
    tmp_path = tmp_path_factory.mktemp(name)
    codes, board_log, output = run_mock_hardware_graph(prefix, standin, tmp_path, RUN_S, ADDED, board_args)
    assert codes == dict.fromkeys(codes, 0), output
    assert ' armed' in board_log, board_log
    return analyze_bag(tmp_path / 'bag'), estimator_diagnostics(tmp_path / 'bag')


def _first_turning_ns(analysis) -> int:
    """The first stamp at which the estimate's yaw rate (its yaw differenced over 50 ms) passes TURNING_RAD_S."""
    rows = sorted(analysis.estimate_rows.items())
    stamps = np.array([s for s, _ in rows], dtype=np.int64)
    yaw = np.unwrap([r[2] for _, r in rows])
    for i, stamp in enumerate(stamps):
        j = np.searchsorted(stamps, stamp - 50_000_000)
        if i > j and abs(yaw[i] - yaw[j]) / ((stamp - stamps[j]) * 1e-9) > TURNING_RAD_S:
            return int(stamp)
    return 0


@pytest.fixture(scope='module')
def healthy_run(prefix, standin, tmp_path_factory):
    return _run(prefix, standin, tmp_path_factory, 'imu_check_healthy', [])


@pytest.fixture(scope='module')
def frozen_run(prefix, standin, tmp_path_factory):
    return _run(prefix, standin, tmp_path_factory, 'imu_check_frozen', ['--imu-fault', 'frozen'])


def test_a_healthy_imu_is_never_refused_when_the_robot_leaves_the_centre(healthy_run):
    analysis, diagnostics = healthy_run
    assert diagnostics and _first_turning_ns(analysis), 'no diagnostics recorded or the robot never turned'
    last = diagnostics[-1][3]
    print(f"\nfrom the centre, DSC, healthy IMU: {last['imu_disagreed']} IMU samples refused, {last['imu_outside_band']} single samples skipped, peak "
          f"disagreeing share {last['imu_disagreement_peak']} (0.8 refuses); {last['steps']} steps")
    assert int(last['imu_disagreed']) == 0, last
    assert not any('disagrees' in message for _, _, message, _ in diagnostics)


def test_a_frozen_imu_is_refused_soon_after_the_robot_turns(frozen_run):
    analysis, diagnostics = frozen_run
    turning_ns = _first_turning_ns(analysis)
    refused = [(stamp, message, values) for stamp, _, message, values in diagnostics if 'disagrees' in message]
    assert turning_ns and refused, diagnostics[-3:]
    stamp, message, values = refused[0]
    print(f'\nfrozen IMU: refused {(stamp - turning_ns) * 1e-9:.2f} s after the yaw rate passed {TURNING_RAD_S} rad/s '
          f"(diagnostics every {DIAGNOSTICS_PERIOD_S} s); {diagnostics[-1][3]['imu_disagreed']} samples refused; {message}")
    assert stamp - turning_ns < REFUSED_WITHIN_S * 1e9
    assert 'wheels only' in message and int(diagnostics[-1][3]['imu_disagreed']) > 0
    assert all(math.isfinite(v) for row in analysis.estimate_rows.values() for v in row)
