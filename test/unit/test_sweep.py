"""wmr_bringup.sweep: the cases of a sweep, parallel runs equal to direct ones, resuming, the summary."""
from __future__ import annotations

import json
import math

import pytest

from wmr_bringup.experiment import MAX_DURATION_S, steady_window
from wmr_bringup.metrics import compute_metrics
from wmr_bringup.offline import simulate_closed_loop
from wmr_bringup.sweep import (RESULTS_FILE, Case, SweepSettings, _run_inputs, expand_cases, run_sweep, spread,
                               summarise, summary_table)

SETTINGS = SweepSettings(duration_s=1.0)


def test_noisy_scenarios_get_every_seed_and_deterministic_ones_one():
    cases = expand_cases(['circle'], ['friction', 'noise_lo'], ['dsc', 'afnndsc'], [3, 4, 5])
    assert [c for c in cases if c.scenario == 'friction'] == [Case('circle', 'friction', 'dsc', 3),
                                                                Case('circle', 'friction', 'afnndsc', 3)]
    assert sorted(c.seed for c in cases if c.scenario == 'noise_lo' and c.controller == 'dsc') == [3, 4, 5]


@pytest.mark.parametrize('arguments, reason', [
    ((['circle'], ['windy'], ['dsc'], [0]), 'unknown scenario'),
    ((['circle'], ['nominal'], ['pid'], [0]), 'unknown controller'),
    ((['spiral'], ['nominal'], ['dsc'], [0]), 'spiral'),
    ((['circle'], ['nominal'], ['dsc'], []), 'seeds'),
])
def test_bad_dimensions_are_refused(arguments, reason):
    with pytest.raises(ValueError, match=reason):
        expand_cases(*arguments)


@pytest.mark.parametrize('settings, reason', [
    ({'rate_hz': 1e308}, 'rate must be > 0 Hz and <= 5000 Hz'),          # OverflowError: a traceback
    ({'rate_hz': math.nan}, 'rate must be'),
    ({'duration_s': 1e308}, 'duration must be > 0 s and <= 2000 s'),     # OverflowError: a traceback
    ({'duration_s': -1.0}, 'duration must be'),
    ({'reference_rate_hz': math.inf}, 'reference_rate_hz must be a finite number > 0'),
])
def test_settings_out_of_bounds_are_refused_with_the_reason(settings, reason):
    with pytest.raises(ValueError, match=reason):
        SweepSettings(**settings)


def test_the_longest_run_is_the_longest_reference_trajectory_publisher_publishes():
    from wmr_control.trajectory_node import MAX_POINTS, MIN_RATE_HZ   # noqa: PLC0415 (rclpy)
    assert MAX_DURATION_S == MAX_POINTS / MIN_RATE_HZ


def test_parallel_sweep_records_the_metrics_of_a_direct_run(tmp_path):
    cases = expand_cases(['circle', 'lemniscate'], ['noise_hi'], ['dsc'], [0, 1])
    outcome = run_sweep(cases, SETTINGS, tmp_path, jobs=2, progress=None)
    assert outcome.ran == 4 and outcome.skipped == 0 and outcome.jobs == 2
    for case, record in zip(cases, outcome.records):
        assert record['case'] == {'trajectory': case.trajectory, 'scenario': 'noise_hi', 'controller': 'dsc',
                                  'seed': case.seed}
        inputs = _run_inputs(case, SETTINGS)
        direct = compute_metrics(simulate_closed_loop(**inputs), steady_window(1.0), 2.5)
        assert record['metrics'] == json.loads(json.dumps(direct.as_dict()))
    # different seeds give different disturbances, hence different runs
    assert outcome.records[0]['metrics'] != outcome.records[1]['metrics']


def test_a_sweep_resumes_from_its_results_file_and_drops_a_cut_off_line(tmp_path):
    first = run_sweep(expand_cases(['circle'], ['noise_lo'], ['dsc'], [0, 1]), SETTINGS, tmp_path, jobs=1,
                      progress=None)
    results = tmp_path / RESULTS_FILE
    with open(results, 'a') as handle:
        handle.write('{"case": {"trajectory": "circ')      # a kill in the middle of a write
    more = run_sweep(expand_cases(['circle'], ['noise_lo'], ['dsc'], [0, 1, 2]), SETTINGS, tmp_path, jobs=1,
                     progress=None)
    assert (more.ran, more.skipped) == (1, 2)
    assert more.records[:2] == first.records
    assert [json.loads(line)['case']['seed'] for line in results.read_text().splitlines()] == [0, 1, 2]
    with pytest.raises(ValueError, match='other settings'):
        run_sweep(expand_cases(['circle'], ['noise_lo'], ['dsc'], [0]), SweepSettings(duration_s=2.0), tmp_path,
                  progress=None)


def test_spread_and_table():
    s = spread([1.0, 2.0, 6.0])
    assert (s.n, s.mean, s.worst) == (3, 3.0, 6.0) and s.std == pytest.approx(math.sqrt(7.0))
    assert spread([5.0]).std == 0.0
    never = spread([1.0, math.inf])
    assert never.worst == math.inf and math.isinf(never.mean)
    records = [{'case': {'trajectory': 'circle', 'scenario': 'noise_lo', 'controller': 'dsc', 'seed': k},
                'metrics': {m: float(k + 1) for m in ('max_e_x_m', 'max_e_y_m', 'max_e_chi_rad', 'max_e_theta_rad',
                                                      'rms_e_x_m', 'rms_e_y_m', 'rms_e_theta_rad', 't_1cm_s',
                                                      'peak_torque_window_nm', 'torque_tv_nm_per_s', 'flip_fraction')}}
               for k in range(3)]
    summary = summarise(records)
    assert list(summary) == [('circle', 'noise_lo', 'dsc')]
    assert summary[('circle', 'noise_lo', 'dsc')]['max_e_x_m'] == spread([1.0, 2.0, 3.0])
    assert '2 ± 1 (3)' in summary_table(summary)
