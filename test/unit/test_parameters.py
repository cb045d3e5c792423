"""The parameter tables (wmr_common.parameters): any value of any type is judged, never a crash."""
import array
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wmr_common.parameters import (
    BOOL,
    FLOAT,
    FLOAT_LIST,
    INT,
    INT_LIST,
    STR,
    STR_LIST,
    Param,
    ParameterError,
    Schema,
    check_config,
    flatten,
    render_markdown,
)

# every type a ROS parameter can carry, and then some (None, dicts, objects, numpy)
scalars = st.one_of(st.none(), st.booleans(), st.integers(), st.floats(allow_nan=True, allow_infinity=True),
                    st.text(max_size=10), st.binary(max_size=4))
any_value = st.one_of(scalars, st.lists(scalars, max_size=7), st.dictionaries(st.text(max_size=3), scalars, max_size=2),
                      st.builds(object), st.lists(st.floats(), max_size=7).map(np.array))

TABLE = (
    Param('timeout_s', FLOAT, 0.1, 'a time-out', 's', gt=0, le=0.5, dynamic=True),
    Param('count', INT, 3, 'a count', ge=1, le=10, dynamic=True),
    Param('enabled', BOOL, True, 'a switch', dynamic=True),
    Param('mode', STR, 'a', 'a choice', choices=('a', 'b'), dynamic=True),
    Param('name', STR, 'x', 'a name', non_empty=True),
    Param('covariance', FLOAT_LIST, (1.0, 2.0, 3.0), 'variances', length=3, ge=0, dynamic=True),
    Param('bauds', INT_LIST, (9600,), 'rates', ge=1, dynamic=True),
    Param('axes', STR_LIST, ('+x',), 'axes', choices=('+x', '-x'), dynamic=True),
    Param('override', FLOAT, None, 'unset or a number', optional=True, gt=0, dynamic=True),
)


def _limited_to_half(values):
    if values['timeout_s'] * values['count'] > 1.0:
        raise ValueError('timeout_s × count must not exceed 1 s')


SCHEMA = Schema('demo', TABLE, checks=(_limited_to_half,))


@settings(max_examples=300, deadline=None)
@given(index=st.integers(0, len(TABLE) - 1), value=any_value)
def test_any_value_of_any_type_is_accepted_or_refused_with_the_reason(index, value):
    param = TABLE[index]
    try:
        checked = param.check(value)
    except ParameterError as error:
        assert str(error).startswith(f'{param.name} must be ') and ', got ' in str(error)
        return
    assert param.check(checked) == checked   # normalised values are valid and stable


@settings(max_examples=200, deadline=None)
@given(changes=st.dictionaries(st.sampled_from([p.name for p in TABLE] + ['bogus']), any_value, max_size=3))
def test_an_update_is_all_or_nothing(changes):
    current = SCHEMA.validate({})
    before = dict(current)
    try:
        updated = SCHEMA.update(current, changes)
    except ParameterError as error:
        assert str(error)
        assert current == before
        return
    assert set(changes) <= {p.name for p in TABLE if p.dynamic}
    assert SCHEMA.validate(updated) == updated


@pytest.mark.parametrize('name, value, reason', [
    ('timeout_s', 1e9, 'timeout_s must be > 0 and <= 0.5, got 1000000000.0'),
    ('timeout_s', 0, 'timeout_s must be > 0 and <= 0.5, got 0'),
    ('timeout_s', math.nan, 'timeout_s must be finite, got nan'),
    ('timeout_s', [0.1], 'timeout_s must be a number > 0 and <= 0.5, got [0.1]'),
    ('timeout_s', True, 'timeout_s must be a number > 0 and <= 0.5, got True'),
    ('timeout_s', '0.1', "timeout_s must be a number > 0 and <= 0.5, got '0.1'"),
    ('count', 2.0, 'count must be an integer in [1, 10], got 2.0'),
    ('count', 11, 'count must be an integer in [1, 10], got 11'),
    ('enabled', 1, 'enabled must be true or false, got 1'),
    ('mode', 'c', "mode must be one of a | b, got 'c'"),
    ('name', '', "name must be a non-empty string, got ''"),
    ('covariance', 1.0, 'covariance must be 3 finite numbers >= 0, got 1.0'),
    ('covariance', [1.0, -1.0, 0.0], 'covariance must be 3 finite numbers >= 0, got [1.0, -1.0, 0.0]'),
    ('covariance', 'abc', "covariance must be 3 finite numbers >= 0, got 'abc'"),
    ('bauds', [9600.0], 'bauds must be a list of integers >= 1, got [9600.0]'),
    ('axes', ['+z'], "axes must be a list of strings, each one of +x | -x, got ['+z']"),
    ('override', -1.0, 'override must be > 0, got -1.0'),
])
def test_refusals_say_what_is_wanted(name, value, reason):
    with pytest.raises(ParameterError) as error:
        SCHEMA.by_name[name].check(value)
    assert str(error.value) == reason


def test_values_are_normalised():
    assert TABLE[0].check(1 if False else 0.25) == 0.25 and isinstance(TABLE[0].check(0.25), float)
    assert TABLE[5].check([1, 2, 3]) == (1.0, 2.0, 3.0)
    assert TABLE[5].check(array.array('d', [1, 2, 3])) == (1.0, 2.0, 3.0)
    assert TABLE[5].check(np.array([1.0, 2.0, 3.0])) == (1.0, 2.0, 3.0)
    assert TABLE[8].check(None) is None
    assert Param('t', FLOAT, 1.0, '').check(3) == 3.0 and isinstance(Param('t', FLOAT, 1.0, '').check(3), float)


def test_start_up_parameters_and_unset_values_are_refused_at_run_time():
    current = SCHEMA.validate({})
    with pytest.raises(ParameterError, match='name is fixed at start-up; restart demo to change it'):
        SCHEMA.update(current, {'name': 'y'})
    with pytest.raises(ParameterError, match='override cannot be unset at run time'):
        SCHEMA.update(current, {'override': None})
    with pytest.raises(ParameterError, match='unknown parameter bogus'):
        SCHEMA.update(current, {'bogus': 1})


def test_cross_checks_refuse_the_whole_change_with_their_reason():
    current = SCHEMA.validate({})
    with pytest.raises(ParameterError, match='must not exceed 1 s'):
        SCHEMA.update(current, {'timeout_s': 0.5, 'count': 3})
    assert SCHEMA.update(current, {'timeout_s': 0.5, 'count': 2})['timeout_s'] == 0.5

    def trips(values):
        return values['count'] + 'x'   # a check with a bug: TypeError is a refusal too
    with pytest.raises(ParameterError, match='unsupported operand'):
        Schema('demo', TABLE, checks=(trips,)).validate({})


def test_an_invalid_default_or_a_duplicate_name_is_a_programming_error():
    with pytest.raises(ParameterError):
        Param('t', FLOAT, -1.0, '', gt=0)
    with pytest.raises(TypeError, match='declared twice'):
        Schema('demo', (TABLE[0], TABLE[0]))


def test_config_files_flatten_to_parameter_names_and_are_checked():
    assert flatten({'robot': {'mass_kg': 13.0}, 'a': [1]}) == {'robot.mass_kg': 13.0, 'a': [1]}
    assert check_config(SCHEMA, {'timeout_s': 0.2}) == {'timeout_s': 0.2}
    with pytest.raises(ParameterError, match='unknown parameter'):
        check_config(SCHEMA, {'timeout': 0.2})


def test_the_markdown_table_has_one_row_per_parameter():
    text = render_markdown(SCHEMA)
    rows = text.splitlines()
    assert rows[0].startswith('| parameter | type | default | unit | accepts | run time |') and len(rows) == 2 + len(TABLE)
    assert '| `timeout_s` | float | 0.1 | s | a finite number > 0 and <= 0.5 | yes | a time-out |' in rows
    assert '| `mode` | str | `a` |  | one of a \\| b | yes | a choice |' in rows
