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
from dataclasses import fields
from typing import Any

import numpy as np

__all__ = [
    "is_finite_number",
    "require",
    "require_below",
    "require_count",
    "require_field_types",
    "require_fields_finite",
    "require_finite",
    "require_non_negative",
    "require_positive",
]

_REAL_TYPES = (int, float, np.integer, np.floating)


def _is_number(value: object) -> bool:
    return isinstance(value, _REAL_TYPES) and not isinstance(value, bool)


def is_finite_number(value: object) -> bool:
    """True for a finite real number (numpy scalars and bools included: a bool is a valid
    0/1 input value); never raises, so the hot path can use it."""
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


def _flat(value: tuple) -> list[object]:
    out: list[object] = []
    for item in value:
        out.extend(_flat(item) if isinstance(item, tuple) else (item,))
    return out
