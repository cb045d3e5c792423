"""Text tables of tracking metrics, in the form of the paper's Table 4 (pure)."""
from __future__ import annotations

import math
from typing import Mapping

from wmr_bringup.metrics import Metrics
from wmr_control.tracking import ALGORITHMS

# The paper's Table 4: circle with friction variation, max |error| after the transient (docs/controllers.md §12.3).
PAPER_TABLE_4 = {'dsc': (0.1452, 0.1683, 0.00652), 'afdsc': (0.00136, 0.00415, 0.000452),
                 'afnndsc': (0.000572, 0.000523, 0.000394)}
LABELS = {name: algorithm.label for name, algorithm in ALGORITHMS.items()}


def _g(value: float) -> str:
    return 'never' if math.isinf(value) else f'{value:.3g}'


def metrics_table(rows: Mapping[str, Metrics], with_paper: bool = False) -> str:
    """One row per controller: max |e_x|, |e_y|, |e_θ| (Table 4), e_χ, RMS, t_1cm, torque figures."""
    header = ['controller', 'max|e_x| m', 'max|e_y| m', 'max|e_th| rad', 'max|e_chi| rad', 'rms e_x m', 'rms e_y m',
              't_1cm s', 'peak tau Nm', 'TV Nm/s']
    if with_paper:
        header += ['paper x / y / angle']
    lines = []
    for name, m in rows.items():
        row = [LABELS.get(name, name), _g(m.max_e_x_m), _g(m.max_e_y_m), _g(m.max_e_theta_rad), _g(m.max_e_chi_rad),
               _g(m.rms_e_x_m), _g(m.rms_e_y_m), _g(m.t_1cm_s), f'{m.peak_torque_run_nm:.3g} / {m.peak_torque_window_nm:.3g}',
               _g(m.torque_tv_nm_per_s)]
        if with_paper:
            paper = PAPER_TABLE_4.get(name)
            row.append(' / '.join(f'{v:.3g}' for v in paper) if paper else '')
        lines.append(row)
    widths = [max(len(r[i]) for r in [header] + lines) for i in range(len(header))]
    render = lambda r: '  '.join(c.rjust(w) if i else c.ljust(w) for i, (c, w) in enumerate(zip(r, widths)))  # noqa: E731
    window = next(iter(rows.values())).window_s if rows else (0, 0)
    return '\n'.join([f'steady window {window[0]:g}-{window[1]:g} s; errors actual - reference, world axes; '
                      'peak tau = whole run / window', render(header), render(['-' * w for w in widths])]
                     + [render(r) for r in lines])
