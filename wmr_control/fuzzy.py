"""AFDSC fuzzy gain scheduler: 5×5 zero-order Sugeno rule base with SumPROD inference (docs/controllers.md §6).

Per axis, the normalised error ē and error rate ē̇ (both clipped to [−1, 1]) are fuzzified by five
triangles NB, NS, Z, PS, PB (Table 1); each rule (ė row, e column) fires with the product of its two
memberships and votes for a singleton (Table 2 → Table 3); the output is the weighted average.

Both partitions sum to one and at most two neighbouring sets of each input are non-zero, so only
the four rules of one grid cell fire and Σ w = 1: the output is the bilinear interpolation of the
singleton table at (ē, ē̇). `schedule()` evaluates exactly those four rules (the other 21 weights
are zero) in a precomputed bilinear form per cell, which keeps it near one microsecond.
"""
from __future__ import annotations

SET_PEAKS = (-1.0, -0.5, 0.0, 0.5, 1.0)     # NB, NS, Z, PS, PB
SET_HALF_WIDTH = 0.5

# Table 3: output singletons.
C1_SINGLETONS = {'VS': 1.5, 'S': 4.25, 'M': 6.5, 'B': 8.0, 'VB': 10.0}
C23_SINGLETONS = {'VS': 20.0, 'S': 25.0, 'M': 30.0, 'B': 35.0, 'VB': 40.0}

# Table 2: rows ė = NB..PB, columns e = NB..PB; entry (c1 label, c2 = c3 label).
RULE_TABLE = (
    (('M', 'M'), ('S', 'B'), ('VS', 'VB'), ('S', 'B'), ('M', 'M')),
    (('B', 'S'), ('M', 'M'), ('S', 'B'), ('M', 'M'), ('B', 'S')),
    (('VS', 'VB'), ('B', 'S'), ('M', 'M'), ('B', 'S'), ('VS', 'VB')),
    (('B', 'S'), ('M', 'M'), ('S', 'B'), ('M', 'M'), ('B', 'S')),
    (('M', 'M'), ('S', 'B'), ('VS', 'VB'), ('S', 'B'), ('M', 'M')),
)

C1_TABLE = tuple(tuple(C1_SINGLETONS[c1] for c1, _ in row) for row in RULE_TABLE)
C23_TABLE = tuple(tuple(C23_SINGLETONS[c23] for _, c23 in row) for row in RULE_TABLE)

C23_MAX = max(C23_SINGLETONS.values())
"""Largest scheduled c2 = c3 (the output is a convex combination of the singletons)."""


def _cell_coefficients(j: int, k: int) -> tuple[float, ...]:
    """Bilinear form a + b f_e + (c + d f_e) f_r of both outputs on cell (row j, column k).

    With memberships (1 − f_r, f_r) of rows j, j+1 and (1 − f_e, f_e) of columns k, k+1, the four
    fired rules give Σ w y = y00 + (y01 − y00) f_e + (y10 − y00) f_r + (y11 − y10 − y01 + y00) f_e f_r.
    """
    coefficients = []
    for table in (C1_TABLE, C23_TABLE):
        y00, y01, y10, y11 = table[j][k], table[j][k + 1], table[j + 1][k], table[j + 1][k + 1]
        coefficients += [y00, y01 - y00, y10 - y00, y11 - y10 - y01 + y00]
    return tuple(coefficients)


_CELLS = tuple(_cell_coefficients(j, k) for j in range(4) for k in range(4))


def _clip_unit(u: float) -> float:
    return -1.0 if u < -1.0 else (1.0 if u > 1.0 else u)


def memberships(u: float) -> tuple[float, float, float, float, float]:
    """Table 1 memberships (NB, NS, Z, PS, PB) of a normalised input; clipping makes NB/PB shoulders."""
    u = _clip_unit(u)
    return tuple(max(0.0, 1.0 - abs(u - peak) / SET_HALF_WIDTH) for peak in SET_PEAKS)


def schedule(error_normalised: float, rate_normalised: float) -> tuple[float, float]:
    """SumPROD output (c1, c2 = c3) of one axis from ē = e/E and ē̇ = ė/Ė (clipped here to [−1, 1])."""
    # Position of each clipped input on the peak grid (0..4), its cell index and the membership f of the
    # upper set of the cell (the lower one has 1 − f): the only non-zero memberships.
    pe = 2.0 * (_clip_unit(error_normalised) + 1.0)
    pr = 2.0 * (_clip_unit(rate_normalised) + 1.0)
    k = 3 if pe >= 3.0 else int(pe)
    j = 3 if pr >= 3.0 else int(pr)
    fe, fr = pe - k, pr - j
    a1, b1, c1, d1, a23, b23, c23, d23 = _CELLS[4 * j + k]
    return a1 + b1 * fe + (c1 + d1 * fe) * fr, a23 + b23 * fe + (c23 + d23 * fe) * fr
