"""Parameter checks shared by the firmware: a bad value raises ValueError naming it and its value.

For constructors and set-up (parameter dataclasses, function arguments), not for the per-step
input checks of the hot path. A number is an int or a float, not a bool. Each check returns the
value it was given, so it can be used in an expression.
"""

from __future__ import annotations

import math

__all__ = ["require_count", "require_finite", "require_non_negative", "require_positive"]


def _is_number(value: object) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def require_finite(name: str, value: float) -> float:
    """value if it is a finite number, else ValueError naming name and value."""
    if not (_is_number(value) and math.isfinite(value)):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    return value


def require_positive(name: str, value: float) -> float:
    """value if it is a finite number > 0, else ValueError naming name and value."""
    if not (_is_number(value) and math.isfinite(value) and value > 0.0):
        raise ValueError(f"{name} must be a finite positive number, got {value!r}")
    return value


def require_non_negative(name: str, value: float) -> float:
    """value if it is a finite number >= 0, else ValueError naming name and value."""
    if not (_is_number(value) and math.isfinite(value) and value >= 0.0):
        raise ValueError(f"{name} must be a finite non-negative number, got {value!r}")
    return value


def require_count(name: str, value: int, minimum: int = 1) -> int:
    """value if it is an integer (not a bool) >= minimum, else ValueError naming name and value."""
    if not (isinstance(value, int) and not isinstance(value, bool) and value >= minimum):
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return value
