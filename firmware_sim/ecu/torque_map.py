"""Driver demand torque map: bilinear interpolation over (pedal, engine speed), clamped at the
edges of the breakpoint grid. Pure functions."""

from __future__ import annotations

from bisect import bisect_right
from collections.abc import Sequence


def _bracket(bp: Sequence[float], x: float) -> tuple[int, float]:
    """Index i and weight t with x = (1 - t) bp[i] + t bp[i + 1], clamped to the grid."""
    if x <= bp[0]:
        return 0, 0.0
    if x >= bp[-1]:
        return len(bp) - 2, 1.0
    i = bisect_right(bp, x) - 1
    return i, (x - bp[i]) / (bp[i + 1] - bp[i])


def interpolate_map(
    row_breakpoints: Sequence[float],
    column_breakpoints: Sequence[float],
    table: Sequence[Sequence[float]],
    row_value: float,
    column_value: float,
) -> float:
    """Bilinear interpolation of ``table[row][column]``; inputs outside the grid are clamped."""
    i, ti = _bracket(row_breakpoints, row_value)
    j, tj = _bracket(column_breakpoints, column_value)
    low = (1.0 - tj) * table[i][j] + tj * table[i][j + 1]
    high = (1.0 - tj) * table[i + 1][j] + tj * table[i + 1][j + 1]
    return (1.0 - ti) * low + ti * high
