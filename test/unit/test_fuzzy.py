"""The §6 fuzzy scheduler: Table 1-3 at the rule-grid points, SumPROD semantics, continuity, bounds."""
from __future__ import annotations

import itertools

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wmr_control import fuzzy

# docs/controllers.md §6 Table 2 as printed (rows ė NB..PB, columns e NB..PB, entry c1(c2,c3)) and Table 3.
TABLE_2 = """
M(M)   S(B)  VS(VB) S(B)  M(M)
B(S)   M(M)  S(B)   M(M)  B(S)
VS(VB) B(S)  M(M)   B(S)  VS(VB)
B(S)   M(M)  S(B)   M(M)  B(S)
M(M)   S(B)  VS(VB) S(B)  M(M)
"""
C1_VALUES = {'VS': 1.5, 'S': 4.25, 'M': 6.5, 'B': 8.0, 'VB': 10.0}
C23_VALUES = {'VS': 20.0, 'S': 25.0, 'M': 30.0, 'B': 35.0, 'VB': 40.0}
PEAKS = (-1.0, -0.5, 0.0, 0.5, 1.0)


def table_2_entries():
    for j, row in enumerate(TABLE_2.split('\n')[1:-1]):
        for k, cell in enumerate(row.split()):
            c1, c23 = cell.rstrip(')').split('(')
            yield j, k, C1_VALUES[c1], C23_VALUES[c23]


def dense_sumprod(e: float, e_dot: float) -> tuple[float, float]:
    """All 25 rules: product firing, product implication, sum aggregation, weighted-average defuzzification."""
    mu_e, mu_r = fuzzy.memberships(e), fuzzy.memberships(e_dot)
    num1 = num23 = den = 0.0
    for j, k, c1, c23 in table_2_entries():
        w = mu_r[j] * mu_e[k]
        num1, num23, den = num1 + w * c1, num23 + w * c23, den + w
    return num1 / den, num23 / den


inputs = st.floats(min_value=-3.0, max_value=3.0, allow_nan=False)


def test_outputs_at_the_rule_grid_points_are_the_table_singletons():
    entries = list(table_2_entries())
    assert len(entries) == 25
    for j, k, c1, c23 in entries:
        assert fuzzy.schedule(PEAKS[k], PEAKS[j]) == pytest.approx((c1, c23), abs=1e-12), (j, k)


def test_steady_state_gains_are_m_m():
    assert fuzzy.schedule(0.0, 0.0) == pytest.approx((6.5, 30.0), abs=1e-12)


@given(inputs)
def test_memberships_sum_to_one_and_at_most_two_neighbours_fire(u):
    mu = fuzzy.memberships(u)
    assert sum(mu) == pytest.approx(1.0, abs=1e-12)
    assert all(0.0 <= m <= 1.0 for m in mu)
    fired = [i for i, m in enumerate(mu) if m > 0]
    assert len(fired) <= 2 and (len(fired) < 2 or fired[1] == fired[0] + 1)


def test_end_sets_are_shoulders():
    assert fuzzy.memberships(-7.0) == (1.0, 0.0, 0.0, 0.0, 0.0)
    assert fuzzy.memberships(1.5) == (0.0, 0.0, 0.0, 0.0, 1.0)


@given(inputs, inputs)
def test_schedule_equals_the_dense_sumprod_system(e, e_dot):
    assert fuzzy.schedule(e, e_dot) == pytest.approx(dense_sumprod(e, e_dot), abs=1e-9)


@given(inputs, inputs)
def test_outputs_are_bounded_by_the_extreme_singletons(e, e_dot):
    c1, c23 = fuzzy.schedule(e, e_dot)
    assert 1.5 - 1e-12 <= c1 <= 10.0 + 1e-12
    assert 20.0 - 1e-12 <= c23 <= 40.0 + 1e-12


@given(inputs, inputs)
def test_rule_base_is_symmetric_in_sign(e, e_dot):
    reference = fuzzy.schedule(e, e_dot)
    assert fuzzy.schedule(-e, e_dot) == pytest.approx(reference, abs=1e-9)
    assert fuzzy.schedule(e, -e_dot) == pytest.approx(reference, abs=1e-9)


def lipschitz_bounds() -> tuple[float, float]:
    """Per-input slope bound of the piecewise-bilinear output: the largest singleton difference between
    grid neighbours divided by the grid spacing 0.5 (c1: 6.5/0.5, c2 = c3: 15/0.5)."""
    grid = {(j, k): (c1, c23) for j, k, c1, c23 in table_2_entries()}
    bounds = []
    for out in (0, 1):
        steps = [abs(grid[j, k][out] - grid[j + dj, k + dk][out])
                 for (j, k) in grid for dj, dk in ((0, 1), (1, 0)) if (j + dj, k + dk) in grid]
        bounds.append(max(steps) / 0.5)
    return bounds[0], bounds[1]


LIPSCHITZ = lipschitz_bounds()


@settings(max_examples=300)
@given(inputs, inputs, st.floats(-1e-3, 1e-3), st.floats(-1e-3, 1e-3))
def test_small_input_change_gives_small_output_change(e, e_dot, de, dr):
    a, b = fuzzy.schedule(e, e_dot), fuzzy.schedule(e + de, e_dot + dr)
    for before, after, bound in zip(a, b, LIPSCHITZ):
        assert abs(after - before) <= bound * (abs(de) + abs(dr)) + 1e-12


def test_continuous_across_every_cell_border():
    eps = 1e-9
    for border, other in itertools.product((-0.5, 0.0, 0.5), (-0.8, -0.3, 0.0, 0.2, 0.9)):
        for left, right in (((border - eps, other), (border + eps, other)),
                            ((other, border - eps), (other, border + eps))):
            a, b = fuzzy.schedule(*left), fuzzy.schedule(*right)
            assert a == pytest.approx(b, abs=1e-6)
