"""Parameter checks shared by the firmware and the rig: a bad value raises ValueError naming it.

For constructors and set-up (parameter dataclasses, function arguments), not for the per-step
input checks of the hot path, which report a status instead of raising (`is_finite_number`
is their non-raising test). Every message has the form ``<name> must <rule>, got <value>``. A
number is an int or a float (numpy scalars included), not a bool. Each ``require_*`` returns the value it was given, so
it can be used in an expression. The rig (`hil`) uses these too: the firmware may not import
the rig, so the one helper lives here.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import fields
from types import MappingProxyType
from typing import Any, TypeGuard, TypeVar

import numpy as np

__all__ = [
    "is_finite_number",
    "require",
    "require_below",
    "require_count",
    "require_field_types",
    "require_fields_finite",
    "require_finite",
    "require_in_range",
    "require_non_negative",
    "require_positive",
    "require_ranges",
    "with_ranges",
]

Range = tuple[float, float]
_T = TypeVar("_T", bound=type)

_REAL_TYPES = (int, float, np.integer, np.floating)


def _is_number(value: object) -> bool:
    return isinstance(value, _REAL_TYPES) and not isinstance(value, bool)


def is_finite_number(value: object) -> TypeGuard[float]:
    """True for a finite real number (numpy scalars and bools included: a bool is a valid
    0/1 input value); never raises, so the hot path can use it. To the type checker a value
    it accepts is a float (an int, bool or numpy scalar is used as one)."""
    if type(value) is float:  # the common case, first
        return math.isfinite(value)
    return isinstance(value, _REAL_TYPES) and math.isfinite(value)


def require(ok: bool, name: str, value: object, rule: str) -> None:
    """ValueError ``<name> must <rule>, got <value>`` unless ok (rule: e.g. "be > 0")."""
    if not ok:
        raise ValueError(f"{name} must {rule}, got {value!r}")


def require_finite(name: str, value: float) -> float:
    """value if it is a finite number, else ValueError naming name and value."""
    require(_is_number(value) and math.isfinite(value), name, value, "be a finite number")
    return value


def require_positive(name: str, value: float) -> float:
    """value if it is a finite number > 0, else ValueError naming name and value."""
    ok = _is_number(value) and math.isfinite(value) and value > 0.0
    require(ok, name, value, "be a finite positive number")
    return value


def require_non_negative(name: str, value: float) -> float:
    """value if it is a finite number >= 0, else ValueError naming name and value."""
    ok = _is_number(value) and math.isfinite(value) and value >= 0.0
    require(ok, name, value, "be a finite non-negative number")
    return value


def require_count(name: str, value: int, minimum: int = 1) -> int:
    """value if it is an integer (not a bool) >= minimum, else ValueError naming name and value."""
    ok = isinstance(value, int) and not isinstance(value, bool) and value >= minimum
    require(ok, name, value, f"be an integer >= {minimum}")
    return value


def require_below(
    name: str, value: float, other_name: str, other: float, *, strict: bool = True
) -> float:
    """value if value < other (value <= other when not strict), else ValueError naming both."""
    ok = value < other if strict else value <= other
    require(ok, name, value, f"be {'below' if strict else 'at most'} {other_name}={other!r}")
    return value


def require_in_range(name: str, value: float, low: float, high: float) -> float:
    """value if it is a finite number in the closed range [low, high], else ValueError
    ``<name> must be in [low, high], got <value>``."""
    ok = _is_number(value) and math.isfinite(value) and low <= value <= high
    require(ok, name, value, f"be in {_range_text((low, high))}")
    return value


def require_ranges(
    obj: Any, ranges: Mapping[str, Range] | None = None, *, qualified: bool = True
) -> None:
    """Every field of the dataclass obj named in `ranges` (default: its class's ``RANGES``, see
    `with_ranges`) lies in its closed range, each element of a tuple field too (an optional
    field left at None is not checked); the message names ``<Class>.<field>`` (``<field>``
    when not `qualified`; ``[i]`` appended for an element), the value and the range."""
    cls = f"{type(obj).__name__}." if qualified else ""
    for name, (low, high) in (type(obj).RANGES if ranges is None else ranges).items():
        value = getattr(obj, name)
        if value is None:
            continue
        if isinstance(value, tuple):
            for i, item in enumerate(_flat(value)):
                require_in_range(f"{cls}{name}[{i}]", item, low, high)
        else:
            require_in_range(f"{cls}{name}", value, low, high)


def with_ranges(ranges: Mapping[str, Range]) -> Callable[[_T], _T]:
    """Class decorator (put it above ``@dataclass``): the accepted closed range of each named
    field, the one source of both the check and its documentation. It stores the ranges as the
    class's read-only ``RANGES`` (checked by `require_ranges(self)` in ``__post_init__``) and
    lists them at the end of the class docstring."""

    def decorate(cls: _T) -> _T:
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(ranges) - names)
        if unknown:
            raise TypeError(f"{cls.__name__}: ranges for unknown fields {unknown}")
        for name, (low, high) in ranges.items():
            if not (math.isfinite(low) and math.isfinite(high) and low < high):
                raise TypeError(f"{cls.__name__}.{name}: bad range {(low, high)!r}")
        target: type[Any] = cls
        target.RANGES = MappingProxyType(dict(ranges))
        lines = [f"    - {name}: {_range_text(r)}" for name, r in ranges.items()]
        doc = (cls.__doc__ or "").rstrip()
        cls.__doc__ = (
            f"{doc}\n\n    Accepted ranges (closed; checked at construction):\n" + "\n".join(lines)
        )
        return cls

    return decorate


def _range_text(r: Range) -> str:
    return f"[{_num(r[0])}, {_num(r[1])}]"


def _num(v: float) -> str:
    return str(int(v)) if float(v).is_integer() and abs(v) < 1e16 else f"{v:g}"


def require_fields_finite(obj: Any) -> None:
    """Every float field of the dataclass obj (and every float in a tuple field) is finite."""
    cls = type(obj).__name__
    for f in fields(obj):
        value = getattr(obj, f.name)
        items = _flat(value) if isinstance(value, tuple) else (value,)
        ok = all(math.isfinite(v) for v in items if isinstance(v, float))
        require(ok, f"{cls}.{f.name}", value, "be finite")


def require_field_types(obj: Any) -> None:
    """Fields annotated ``int`` hold an integer (not a bool), fields annotated ``float`` a
    finite number; the message names ``<Class>.<field>``."""
    cls = type(obj).__name__
    for f in fields(obj):
        value = getattr(obj, f.name)
        if f.type in ("int", int):
            ok = isinstance(value, int) and not isinstance(value, bool)
            require(ok, f"{cls}.{f.name}", value, "be an integer")
        elif f.type in ("float", float):
            require_finite(f"{cls}.{f.name}", value)


def _flat(value: tuple[Any, ...]) -> list[Any]:
    out: list[Any] = []
    for item in value:
        out.extend(_flat(item) if isinstance(item, tuple) else (item,))
    return out
