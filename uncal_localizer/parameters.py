"""
ROS-free parameter tables, so the node and the offline tools agree on names and defaults.

The node declares them with descriptors; replay reads the same names from a params file.
"""

from dataclasses import dataclass
import math
from typing import Any, Mapping, Optional, Sequence


class ParameterError(ValueError):
    """A parameter value has the wrong type, is out of range or not one of the choices."""


@dataclass(frozen=True)
class ParameterSpec:
    """One parameter: default, documentation, range; `array` is 'integer' or 'double'."""

    name: str
    default: Any
    description: str
    low: Optional[float] = None
    high: Optional[float] = None
    read_only: bool = False
    choices: tuple = ()
    array: Optional[str] = None

    @property
    def is_array(self) -> bool:
        """Return True for array parameters (their default is an empty tuple)."""
        return self.array is not None

    @property
    def documentation(self) -> str:
        """Return the description with the choices and range spelled out."""
        text = self.description
        if self.choices:
            text += ' One of: ' + ', '.join(self.choices) + '.'
        if self.low is not None:
            text += f' Range [{self.low:g}, {self.high:g}].'
        return text

    def check(self, value: Any) -> Any:
        """Return value converted to the spec's type, or raise ParameterError saying why."""
        if self.is_array:
            return self._check_array(value)
        expected = type(self.default)
        if expected is float and isinstance(value, int) and not isinstance(value, bool):
            try:
                value = float(value)
            except OverflowError:
                raise ParameterError(f'parameter {self.name} = {value} is too large for a '
                                     'double') from None
        if type(value) is not expected:
            raise ParameterError(f'parameter {self.name} must be a {expected.__name__}; '
                                 f'got {value!r}')
        if self.choices and value not in self.choices:
            raise ParameterError(f"parameter {self.name} = '{value}' is not one of "
                                 + ', '.join(self.choices))
        if self.low is not None and expected in (int, float):
            if not (math.isfinite(value) and self.low <= value <= self.high):
                raise ParameterError(f'parameter {self.name} = {value} is outside '
                                     f'[{self.low:g}, {self.high:g}]')
        return value

    def _check_array(self, value: Any) -> list:
        if not isinstance(value, (list, tuple)):
            raise ParameterError(f'parameter {self.name} must be a list; got {value!r}')
        want_int = self.array == 'integer'
        for index, item in enumerate(value):
            ok = (isinstance(item, int) if want_int else isinstance(item, (int, float)))
            if isinstance(item, bool) or not ok:
                kind = 'integers' if want_int else 'numbers'
                raise ParameterError(f'parameter {self.name}[{index}] = {item!r}: expected '
                                     f'{kind}')
        if want_int:
            return [int(v) for v in value]
        try:
            return [float(v) for v in value]
        except OverflowError:
            raise ParameterError(f'parameter {self.name} holds an integer too large for a '
                                 'double') from None


def resolve(specs: Sequence[ParameterSpec], given: Mapping[str, Any]) -> dict:
    """Return every spec's value from `given` or its default; refuse bad values."""
    values = {}
    for spec in specs:
        if spec.name in given:
            values[spec.name] = spec.check(given[spec.name])
        else:
            values[spec.name] = [] if spec.is_array else spec.default
    return values


def markdown_table(specs: Sequence[ParameterSpec]) -> str:
    """Return the README's parameter table for these specs."""
    rows = ['| parameter | default | meaning |', '|---|---|---|']
    for spec in specs:
        default = '(unset)' if spec.is_array else f'`{spec.default!r}`'
        note = ' Read-only after start.' if spec.read_only else ''
        rows.append(f'| `{spec.name}` | {default} | {spec.documentation}{note} |')
    return '\n'.join(rows)
