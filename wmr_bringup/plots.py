"""PNG plots like the paper's figures: path against reference, errors per axis, wheel torques,
fuzzy gains c1 and c2 = c3, the network output Φ̂; box plots of a sweep (matplotlib, headless)."""
from __future__ import annotations

import math
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
# the Agg canvas and Figure, not pyplot: no backend selection or figure manager, and 0.1-0.2 s less CPU to
# import in each process that plots (the same pixels; docs/simulator.md "Fifth round")
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from wmr_bringup.bag_analysis import BagAnalysis
from wmr_bringup.report import LABELS


# zlib level 1 instead of PIL's 6: the same pixels (PNG is lossless), a figure 1.6x the bytes, its encoding
# 20 ms instead of 50 (a third of a figure's savefig; docs/simulator.md "Fifth round")
PNG_ENCODING = {'compress_level': 1}


def _figure(figsize: tuple[float, float]) -> Figure:
    """A figure drawn by the Agg canvas (what pyplot's headless Agg backend gives it)."""
    fig = Figure(figsize=figsize)
    FigureCanvasAgg(fig)
    return fig


def _subplots(*grid: int, figsize: tuple[float, float], **kwargs):
    """(figure, axes) as pyplot.subplots makes them."""
    fig = _figure(figsize)
    return fig, fig.subplots(*grid, **kwargs)


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110, pil_kwargs=PNG_ENCODING)
    return path


def _path_axes(ax, analyses: Mapping[str, BagAnalysis]) -> None:
    first = next(iter(analyses.values())).run
    ax.plot(first.x_d, first.y_d, 'k--', lw=1.2, label='reference')
    for name, a in analyses.items():
        ax.plot(a.run.x, a.run.y, lw=1.0, label=LABELS.get(name, name))
    ax.set_xlabel('x [m]')
    ax.set_ylabel('y [m]')
    ax.set_aspect('equal', adjustable='datalim')
    ax.legend(loc='best', fontsize=8)
    ax.set_title('path')


def _errors(run) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """e_x, e_y, e_θ (actual − reference, docs/controllers.md §11)."""
    return run.x - run.x_d, run.y - run.y_d, np.remainder(run.yaw - run.yaw_d + np.pi, 2 * np.pi) - np.pi


def _error_axes(axes, analyses: Mapping[str, BagAnalysis], window) -> None:
    """Errors per axis over the steady window, y limits fitted to the window."""
    in_window = {axis: [] for axis in range(3)}
    for name, a in analyses.items():
        inside = (a.run.t >= window[0]) & (a.run.t <= window[1])
        for axis, (ax, e) in enumerate(zip(axes, _errors(a.run))):
            ax.plot(a.run.t[inside], e[inside], lw=0.8, label=LABELS.get(name, name))
            in_window[axis].append(e[inside])
    for axis, (ax, label) in enumerate(zip(axes, ('e_x [m]', 'e_y [m]', 'e_θ [rad]'))):
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
        ax.set_xlim(*window)
        values = np.concatenate(in_window[axis])
        values = values[np.isfinite(values)]
        if len(values):
            pad = 0.1 * (values.max() - values.min()) or 1e-9
            ax.set_ylim(values.min() - pad, values.max() + pad)
    axes[-1].set_xlabel('t [s]')
    axes[0].legend(loc='best', fontsize=8)


def plot_analysis(analysis: BagAnalysis, folder: Path) -> list[Path]:
    """The figures of one run; gains and Φ̂ only when the bag has controller/state."""
    folder.mkdir(parents=True, exist_ok=True)
    runs = {analysis.label: analysis}
    window = analysis.metrics.window_s
    paths = []
    fig, ax = _subplots(figsize=(6, 6))
    _path_axes(ax, runs)
    paths.append(_save(fig, folder / 'path.png'))
    fig, axes = _subplots(3, 1, figsize=(8, 7), sharex=True)
    _error_axes(axes, runs, window)
    fig.suptitle(f'tracking errors, steady window {window[0]:g}-{window[1]:g} s')
    paths.append(_save(fig, folder / 'errors.png'))
    fig, ax = _subplots(figsize=(8, 4))
    ax.plot(analysis.run.t, analysis.run.torque_left, lw=0.8, label='left')
    ax.plot(analysis.run.t, analysis.run.torque_right, lw=0.8, label='right')
    ax.set_xlabel('t [s]')
    ax.set_ylabel('wheel torque [N·m]')
    ax.legend()
    ax.grid(True, alpha=0.3)
    paths.append(_save(fig, folder / 'torques.png'))
    s = analysis.signals
    if s:
        fig, axes = _subplots(2, 1, figsize=(8, 6), sharex=True)
        for key in ('c1_x', 'c1_y', 'c1_theta'):
            axes[0].plot(s['t'], s[key], lw=0.8, label=key)
        for key in ('c2_v', 'c2_omega'):
            axes[1].plot(s['t'], s[key], lw=0.8, label=key.replace('c2', 'c2 = c3'))
        axes[0].set_ylabel('c1')
        axes[1].set_ylabel('c2 = c3')
        axes[1].set_xlabel('t [s]')
        for ax in axes:
            ax.legend(fontsize=8)
            ax.grid(True, alpha=0.3)
        paths.append(_save(fig, folder / 'gains.png'))
        fig, ax = _subplots(figsize=(8, 4))
        ax.plot(s['t'], s['phi_hat_v_m_s2'], lw=0.8, label='Φ̂ v channel [m/s²]')
        ax.plot(s['t'], s['phi_hat_omega_rad_s2'], lw=0.8, label='Φ̂ ω channel [rad/s²]')
        ax.set_xlabel('t [s]')
        ax.legend()
        ax.grid(True, alpha=0.3)
        paths.append(_save(fig, folder / 'phi_hat.png'))
    return paths


def plot_comparison(analyses: Mapping[str, BagAnalysis], folder: Path) -> list[Path]:
    """One figure with the three controllers: path, and errors over the steady window."""
    folder.mkdir(parents=True, exist_ok=True)
    window = next(iter(analyses.values())).metrics.window_s
    fig = _figure((13, 7))
    grid = fig.add_gridspec(3, 2, width_ratios=(1, 1.4))
    _path_axes(fig.add_subplot(grid[:, 0]), analyses)
    axes = [fig.add_subplot(grid[i, 1]) for i in range(3)]
    _error_axes(axes, analyses, window)
    fig.suptitle('DSC / AFDSC / AFNNDSC: path, and errors in the steady window')
    return [_save(fig, folder / 'comparison.png')]


BOX_METRICS = (('max_e_x_m', 'max|e_x| [m]'), ('max_e_y_m', 'max|e_y| [m]'), ('max_e_theta_rad', 'max|e_θ| [rad]'),
               ('t_1cm_s', 't_1cm [s]'), ('torque_tv_nm_per_s', 'torque TV [N·m/s]'))


def plot_sweep(records: Sequence[dict], folder: Path) -> list[Path]:
    """Box plots of a sweep (wmr_bringup.sweep): one figure per trajectory and scenario, one box per
    controller over the seeds, per metric; error axes logarithmic (the controllers differ by decades)."""
    folder.mkdir(parents=True, exist_ok=True)
    panels: dict[tuple[str, str], dict[str, list[dict]]] = {}
    for record in records:
        case = record['case']
        panels.setdefault((case['trajectory'], case['scenario']), {}).setdefault(case['controller'], []).append(
            record['metrics'])
    paths = []
    for (trajectory, scenario), by_controller in panels.items():
        fig, axes = _subplots(1, len(BOX_METRICS), figsize=(3.2 * len(BOX_METRICS), 3.8))
        names = list(by_controller)
        for ax, (metric, label) in zip(axes, BOX_METRICS):
            data = [[m[metric] for m in by_controller[name] if math.isfinite(m[metric])] for name in names]
            ax.boxplot(data, whis=(0, 100))   # whiskers at the extremes: the worst seed is visible
            ax.set_xticks(range(1, len(names) + 1), [LABELS.get(n, n) for n in names], fontsize=8)
            ax.set_title(label, fontsize=9)
            if metric.startswith('max_e') and all(v > 0 for values in data for v in values):
                ax.set_yscale('log')
            ax.grid(True, alpha=0.3)
        seeds = max(len(v) for v in by_controller.values())
        fig.suptitle(f'{trajectory}, {scenario}: {seeds} seed{"s" if seeds > 1 else " (no noise)"} per controller')
        paths.append(_save(fig, folder / f'sweep-{trajectory}-{scenario}.png'))
    return paths


def plot_estimate(analysis: BagAnalysis, folder: Path | str) -> Path:
    """The state estimator against ground truth: position error, heading error, lateral slip speed."""
    if not analysis.estimate_rows or not analysis.truth_rows:
        raise ValueError('the bag has no odometry/filtered with ground truth to plot')
    stamps = sorted(set(analysis.estimate_rows) & set(analysis.truth_rows))
    t = (np.array(stamps, dtype=np.int64) - analysis.start_ns) / 1e9
    e = np.array([analysis.estimate_rows[s] for s in stamps])
    g = np.array([analysis.truth_rows[s] for s in stamps])
    fig, axes = _subplots(3, 1, figsize=(8, 7), sharex=True)
    axes[0].plot(t, (e[:, 0] - g[:, 0]) * 1e3, lw=0.8, label='x')
    axes[0].plot(t, (e[:, 1] - g[:, 1]) * 1e3, lw=0.8, label='y')
    axes[0].set_ylabel('estimate − truth [mm]')
    axes[0].legend(loc='best', fontsize=8)
    axes[1].plot(t, (np.remainder(e[:, 2] - g[:, 2] + np.pi, 2 * np.pi) - np.pi) * 1e3, lw=0.8)
    axes[1].set_ylabel('heading error [mrad]')
    axes[2].plot(t, g[:, 4] * 1e3, 'k', lw=1.0, label='truth')
    axes[2].plot(t, e[:, 4] * 1e3, lw=0.8, label='estimate')
    axes[2].set_ylabel('η̇ [mm/s]')
    axes[2].set_xlabel('t [s] (from the start of the reference)')
    axes[2].legend(loc='best', fontsize=8)
    for ax in axes:
        ax.grid(True, alpha=0.3)
    axes[0].set_title(f'state estimator vs ground truth ({analysis.label})')
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    return _save(fig, folder / 'estimate_vs_truth.png')
