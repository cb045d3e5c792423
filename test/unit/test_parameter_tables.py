"""Every node's parameter table against the docs and the config files (docs/parameters.md)."""
import math
from pathlib import Path

import pytest
import yaml

from wmr_bringup.parameter_docs import CONFIG_FILES, FOREIGN_CONFIG_FILES, docs_blocks, rendered_docs, schemas
from wmr_common.config import ros_parameters
from wmr_common.parameters import BOOL, FLOAT, FLOAT_LIST, INT, INT_LIST, STR, STR_LIST, check_config, flatten

REPO = Path(__file__).resolve().parents[2]
TABLES = schemas()
DOCS = sorted((REPO / 'docs').glob('*.md'))
PYTHON_TYPES = {BOOL: bool, INT: int, FLOAT: float, STR: str}
ELEMENT = {INT_LIST: INT, FLOAT_LIST: FLOAT, STR_LIST: STR}


@pytest.mark.parametrize('path', DOCS, ids=lambda p: p.name)
def test_the_docs_tables_are_the_code_tables(path):
    assert rendered_docs(path, TABLES) == path.read_text(encoding='utf-8'), \
        f'{path.name}: run `python -m wmr_bringup.parameter_docs`'


def test_every_table_is_in_the_docs():
    shown = [name for path in DOCS for name in docs_blocks(path)]
    assert sorted(shown) == sorted(TABLES)


def test_every_config_file_has_a_table():
    files = {p.name for p in (REPO / 'config').glob('*.yaml') if not p.name.startswith('waypoints_')}
    assert files == set(CONFIG_FILES) | set(FOREIGN_CONFIG_FILES)


@pytest.mark.parametrize('file_name', sorted(CONFIG_FILES))
def test_config_files_hold_known_valid_values_of_the_declared_type_equal_to_the_defaults(file_name):
    schema = TABLES[CONFIG_FILES[file_name]]
    values = flatten(ros_parameters(REPO / 'config' / file_name))
    checked = check_config(schema, values)   # every key known, every value valid
    defaults = schema.defaults()
    for name, value in values.items():
        param = schema.by_name[name]
        if param.type in PYTHON_TYPES:
            assert type(value) is PYTHON_TYPES[param.type], (name, value)
        else:
            assert isinstance(value, list) and all(type(v) is PYTHON_TYPES[ELEMENT[param.type]] for v in value), \
                (name, value)
        assert checked[name] == defaults[name], f'{file_name}: {name} = {value!r}, the table says {defaults[name]!r}'


def test_yaml_1_1_exponent_trap_is_caught():
    # PyYAML (YAML 1.1) needs a dot and a signed exponent: 1.0e6 is a string, 1.0e+6 a float
    assert yaml.safe_load('[1.0e6, 1.0e+6, 1e-3, 1.0e-3]') == ['1.0e6', 1.0e6, '1e-3', 1.0e-3]


def test_every_time_out_and_limit_has_an_upper_bound():
    """issue 10.3: a time-out or limit without an upper bound could be set to 1e9 at run time."""
    unbounded = [f'{table}: {p.name}' for table, schema in TABLES.items() for p in schema.params
                 if p.type == FLOAT and ('timeout' in p.name or p.name.split('.')[-1].startswith('max_')
                                         or 'limit' in p.name) and p.le is None and p.lt is None]
    assert unbounded == []
    for table, name, bound in (('hw_bridge', 'command_timeout_s', 0.5), ('controller', 'odom_timeout_s', 0.5),
                               ('controller', 'imu_timeout_s', 0.5), ('sim_stub', 'command_timeout_s', 0.5)):
        assert TABLES[table].by_name[name].le == bound
    assert math.isfinite(TABLES['robot'].by_name['robot.torque_limit_nm'].le)
