"""The estimator's IMU check (docs/estimation.md §3.12) in the real-time mock-hardware graph: a frozen
emulated IMU (mock_board --imu-fault frozen) is refused soon after the robot, leaving the circle's
centre (the launch's default start), turns. (That a healthy one is never refused, from the centre and
from the circle: test_mock_hardware_graph.py.) The processes and their allowances for a loaded machine
are test_mock_hardware_graph.py's (mock_graph_support); the estimator's diagnostics, recorded at 5 Hz,
are what is asserted on."""
import math

import numpy as np
import pytest
from mock_graph_support import LOADED_MACHINE, estimator_diagnostics, run_mock_hardware_graph

from wmr_bringup.bag_analysis import analyze_bag

pytestmark = [pytest.mark.integration, pytest.mark.realtime, pytest.mark.slow]
RUN_S = 10.0                  # the capture from the centre is in the first 4 s
DIAGNOSTICS_PERIOD_S = 0.2
REFUSED_WITHIN_S = 2.0        # of the estimate's yaw rate passing TURNING_RAD_S (the check persists ~0.5 s; measured 0.76 s)
TURNING_RAD_S = 0.3
ADDED = {**LOADED_MACHINE, 'state_estimator': {**LOADED_MACHINE['state_estimator'], 'diagnostics_period_s': DIAGNOSTICS_PERIOD_S}}


@pytest.fixture(scope='module')
def frozen_run(prefix, standin, tmp_path_factory):
    """The graph from the circle's centre, the emulated IMU frozen: (the bag's analysis, the estimator's diagnostics)."""
    tmp_path = tmp_path_factory.mktemp('imu_check_frozen')
    board_args = ['--imu-fault', 'frozen']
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


def test_a_frozen_imu_is_refused_soon_after_the_robot_turns(frozen_run):
    """Refused (diagnostics WARN with the reason, counted) within REFUSED_WITHIN_S of the robot turning,
    and it stays refused; the estimates stay finite."""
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
