"""Declarative parameter tables: one `Param` per parameter, one `Schema` per node (docs/parameters.md).

The idea of generate_parameter_library (the ROS 2 convention for C++ nodes), in plain Python: each
parameter is declared once, with its type, default, unit, allowed range or choices, whether it may
change at run time and what it means. From that one table the node declares its ROS parameters
(wmr_common.ros_params), every value is validated, run-time changes are applied atomically, the
parameter tables of docs/*.md are rendered and config/*.yaml files are checked.

Validation takes any value of any type: a value that is not what the table says (a string for a
number, a scalar for a list, NaN, a bool for an integer, None) raises ParameterError, a ValueError
whose text is the reason (`command_timeout_s must be a finite number > 0 and <= 0.5, got 1e9`); it
never raises anything else. Pure: no rclpy.
"""
from __future__ import annotations

import array
import math
from dataclasses import dataclass, field, replace
from numbers import Integral, Real
from typing import Any, Callable, Iterable, Mapping

BOOL, INT, FLOAT, STR = 'bool', 'int', 'float', 'str'
INT_LIST, FLOAT_LIST, STR_LIST = 'int[]', 'float[]', 'str[]'
TYPES = (BOOL, INT, FLOAT, STR, INT_LIST, FLOAT_LIST, STR_LIST)
_LISTS = {INT_LIST: INT, FLOAT_LIST: FLOAT, STR_LIST: STR}
_SEQUENCES = (list, tuple, array.array)


class ParameterError(ValueError):
    """A parameter value refused; the text is the reason."""


class _Bad(Exception):
    """An element that fails; `requirement` says what it should be (None: the whole requirement)."""

    def __init__(self, requirement: str | None) -> None:
        super().__init__(requirement)
        self.requirement = requirement


def _fmt(x: Any) -> str:
    return f'{x:g}' if isinstance(x, float) else str(x)


@dataclass(frozen=True)
class Param:
    """One parameter: name, type, default, description, unit and the values it accepts.

    Bounds `gt`/`ge`/`lt`/`le` apply to numbers and to every element of a number list; `choices` to
    strings and to every element of a string list; `length` fixes a list's length. `dynamic`: may
    change at run time (otherwise fixed at start-up). `optional`: None (unset) is a valid value.
    """

    name: str
    type: str
    default: Any
    description: str
    unit: str = ''
    gt: float | None = None
    ge: float | None = None
    lt: float | None = None
    le: float | None = None
    choices: tuple | None = None
    length: int | None = None
    non_empty: bool = False
    dynamic: bool = False
    optional: bool = False

    def __post_init__(self) -> None:
        if self.type not in TYPES:
            raise TypeError(f'{self.name}: unknown parameter type {self.type!r}')
        if self.choices is not None:
            object.__setattr__(self, 'choices', tuple(self.choices))
        if self.default is not None:
            self.check(self.default)   # a table with an invalid default is a programming error

    # --- what the parameter accepts -----------------------------------------------------------

    def _bounds_text(self) -> str:
        low = f'> {_fmt(self.gt)}' if self.gt is not None else f'>= {_fmt(self.ge)}' if self.ge is not None else ''
        high = f'< {_fmt(self.lt)}' if self.lt is not None else f'<= {_fmt(self.le)}' if self.le is not None else ''
        if self.type in (INT, INT_LIST) and self.ge is not None and self.le is not None:
            return f'in [{self.ge}, {self.le}]'
        return ' and '.join(t for t in (low, high) if t)

    def _element_text(self, kind: str, plural: bool) -> str:
        if kind == BOOL:
            return 'true or false'
        if kind == STR:
            if self.choices:
                return f'{"each " if plural else ""}one of {" | ".join(map(str, self.choices))}'
            return 'non-empty strings' if plural and self.non_empty else 'strings' if plural else \
                'a non-empty string' if self.non_empty else 'a string'
        noun = ('integers' if plural else 'an integer') if kind == INT else \
            ('finite numbers' if plural else 'a finite number')
        bounds = self._bounds_text()
        return f'{noun} {bounds}' if bounds else noun

    def requirement(self) -> str:
        """What a valid value is, in words (the error text and the docs' "accepts" column)."""
        if self.type in _LISTS:
            element = self._element_text(_LISTS[self.type], plural=True)
            if element.startswith('each'):
                element = f'strings, {element}'
            if self.length is not None:
                text = f'{self.length} {element}'
            elif self.non_empty and self.type != STR_LIST:
                text = f'a non-empty list of {element}'
            else:
                text = f'a list of {element}'
        else:
            text = self._element_text(self.type, plural=False)
        return f'unset or {text}' if self.optional else text

    def _refuse(self, value: Any, requirement: str | None = None) -> ParameterError:
        try:
            shown = repr(value)
        except Exception:   # a value whose repr fails is still refused with a reason
            shown = f'a {type(value).__name__}'
        if len(shown) > 200:
            shown = shown[:200] + '...'
        return ParameterError(f'{self.name} must be {requirement or self.requirement()}, got {shown}')

    def _element(self, kind: str, value: Any) -> Any:
        """The element normalised (int -> float for numbers); _Bad with what is wrong with it."""
        if kind == BOOL:
            if isinstance(value, bool):
                return value
            raise _Bad(None)
        if kind == STR:
            if not isinstance(value, str) or (self.non_empty and not value) \
                    or (self.choices is not None and value not in self.choices):
                raise _Bad(None)
            return value
        bounds = self._bounds_text()
        if isinstance(value, bool) or not isinstance(value, Real if kind == FLOAT else Integral):
            raise _Bad(f'{"a number" if kind == FLOAT else "an integer"} {bounds}'.rstrip())
        number = float(value) if kind == FLOAT else int(value)
        if kind == FLOAT and not math.isfinite(number):
            raise _Bad('finite')
        if ((self.gt is not None and not number > self.gt) or (self.ge is not None and not number >= self.ge)
                or (self.lt is not None and not number < self.lt) or (self.le is not None and not number <= self.le)
                or (kind == INT and self.choices is not None and number not in self.choices)):
            raise _Bad(f'an integer {bounds}' if kind == INT else bounds)
        return number

    def check(self, value: Any) -> Any:
        """The value normalised (floats for FLOAT, tuples for lists); ParameterError with the reason."""
        try:
            if value is None and self.optional:
                return None
            if self.type not in _LISTS:
                try:
                    return self._element(self.type, value)
                except _Bad as bad:
                    raise self._refuse(value, bad.requirement) from None
            if not isinstance(value, _SEQUENCES) and not hasattr(value, 'tolist'):
                raise self._refuse(value)
            items = value.tolist() if hasattr(value, 'tolist') else list(value)
            if (self.length is not None and len(items) != self.length) or (self.non_empty and not items):
                raise self._refuse(value)
            kind = _LISTS[self.type]
            try:
                return tuple(self._element(kind, item) for item in items)
            except _Bad:
                raise self._refuse(value) from None
        except ParameterError:
            raise
        except Exception:   # whatever the value does, the answer is a refusal
            raise self._refuse(value) from None

    def prefixed(self, prefix: str) -> Param:
        """The same parameter named `<prefix><name>` (a group such as `robot.`)."""
        return replace(self, name=prefix + self.name)


def check_fields(instance: Any, params: Iterable[Param], prefix: str = '') -> None:
    """Validate and normalise the fields of a frozen dataclass named like `params` (without `prefix`).

    The pure cores (GainSet, RobotParams, BridgeConfig, ...) check their fields with the same table
    their node declares, so a value is judged the same way whichever way it arrives.
    """
    for param in params:
        name = param.name[len(prefix):] if prefix and param.name.startswith(prefix) else param.name
        object.__setattr__(instance, name, param.check(getattr(instance, name)))


def by_name(params: Iterable[Param]) -> dict[str, Param]:
    """{name: Param} of a sequence of parameters."""
    return {p.name: p for p in params}


@dataclass(frozen=True)
class Schema:
    """A node's parameter table and the checks that span several parameters.

    `checks` are called with the whole normalised mapping and raise ValueError to refuse it (any other
    exception they raise is a refusal too). `node` names the node in "restart <node>" messages.
    """

    node: str
    params: tuple[Param, ...]
    checks: tuple[Callable[[dict[str, Any]], Any], ...] = field(default=())

    def __post_init__(self) -> None:
        object.__setattr__(self, 'params', tuple(self.params))
        object.__setattr__(self, 'checks', tuple(self.checks))
        names = [p.name for p in self.params]
        duplicates = sorted({n for n in names if names.count(n) > 1})
        if duplicates:
            raise TypeError(f'{self.node}: parameters declared twice: {duplicates}')

    @property
    def by_name(self) -> dict[str, Param]:
        return by_name(self.params)

    def defaults(self) -> dict[str, Any]:
        """{name: default}, normalised."""
        return {p.name: p.check(p.default) if p.default is not None else None for p in self.params}

    def validate(self, values: Mapping[str, Any]) -> dict[str, Any]:
        """Every value checked and normalised, then the cross-parameter checks; a missing value is the
        default. Unknown names are refused. ParameterError with the first reason found."""
        table = self.by_name
        unknown = sorted(set(values) - set(table))
        if unknown:
            raise ParameterError(f'unknown parameter(s) {", ".join(map(str, unknown))} for {self.node}')
        result = {}
        for param in self.params:
            result[param.name] = param.check(values[param.name]) if param.name in values else \
                param.check(param.default)
        for check in self.checks:
            try:
                check(result)
            except Exception as error:   # a check that trips over a value refuses it
                raise ParameterError(str(error) or type(error).__name__) from None
        return result

    def update(self, current: Mapping[str, Any], changes: Mapping[str, Any]) -> dict[str, Any]:
        """The values after `changes`, all validated together; a change of a start-up parameter, an
        unknown name or an unset (None) value is refused. The caller keeps `current` on refusal."""
        table = self.by_name
        for name, value in changes.items():
            param = table.get(name)
            if param is None:
                raise ParameterError(f'unknown parameter {name} for {self.node}')
            if not param.dynamic:
                raise ParameterError(f'{name} is fixed at start-up; restart {self.node} to change it')
            if value is None:
                raise ParameterError(f'{name} cannot be unset at run time')
        return self.validate({**current, **changes})

    def group(self, prefix: str) -> dict[str, Param]:
        """{name without prefix: Param} of the parameters named `<prefix>...`."""
        return {p.name[len(prefix):]: p for p in self.params if p.name.startswith(prefix)}


# --- documentation ----------------------------------------------------------------------------

def _doc_value(value: Any) -> str:
    if value is None:
        return 'unset'
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, (list, tuple)):
        return '[' + ', '.join(_doc_value(v) for v in value) + ']'
    if isinstance(value, float):
        return f'{value:g}'
    if isinstance(value, str):
        return f'`{value}`' if value else '""'
    return str(value)


def render_markdown(schema: Schema, elsewhere: Mapping[str, str] | None = None) -> str:
    """The schema as a Markdown table (docs/*.md hold it between `<!-- parameters: ... -->` markers).

    `elsewhere` maps a group prefix (`robot.`) to where its table is: one row links there instead.
    """
    elsewhere = dict(elsewhere or {})
    linked = set()
    lines = ['| parameter | type | default | unit | accepts | run time | meaning |',
             '|---|---|---|---|---|---|---|']
    for p in schema.params:
        prefix = next((g for g in elsewhere if p.name.startswith(g)), None)
        if prefix is not None:   # the group's first row is the link, its other rows are left out
            if prefix not in linked and elsewhere[prefix]:
                lines.append(f'| `{prefix}*` | | | | | no | {elsewhere[prefix]} |')
            linked.add(prefix)
            continue
        accepts = p.requirement().replace('|', '\\|')
        description = p.description.replace('|', '\\|')
        lines.append(f'| `{p.name}` | {p.type} | {_doc_value(p.default)} | {p.unit} | {accepts} | '
                     f'{"yes" if p.dynamic else "no"} | {description} |')
    return '\n'.join(lines) + '\n'


# --- configuration files ----------------------------------------------------------------------

def flatten(mapping: Mapping[str, Any], prefix: str = '') -> dict[str, Any]:
    """A nested `ros__parameters` mapping as ROS parameter names (`robot: {mass_kg: 13}` ->
    `robot.mass_kg`)."""
    flat = {}
    for key, value in mapping.items():
        name = f'{prefix}{key}'
        if isinstance(value, Mapping):
            flat.update(flatten(value, f'{name}.'))
        else:
            flat[name] = value
    return flat


def check_config(schema: Schema, values: Mapping[str, Any]) -> dict[str, Any]:
    """Validate the flattened contents of a config file against the schema (every key known, every
    value valid); returns the normalised values of the keys the file sets."""
    flat = flatten(values)
    validated = schema.validate(flat)
    return {name: validated[name] for name in flat}


def require_number(name: str, value: Any, **bounds: float) -> float:
    """value as a finite float (bools refused) within `bounds` (gt, ge, lt, le); ParameterError."""
    return Param(name, FLOAT, None, '', **bounds).check(value)


def group_values(values: Mapping[str, Any], prefix: str) -> dict[str, Any]:
    """{name without prefix: value} of the values named `<prefix>...` (e.g. the `robot.` group)."""
    return {name[len(prefix):]: value for name, value in values.items() if name.startswith(prefix)}
