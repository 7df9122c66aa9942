"""A trace's columns are held as raw integers and given back bit for bit (hil.analysis.columns)."""

from __future__ import annotations

import numpy as np

from hil.analysis.columns import CHUNK, Column, Columns


def _filled(values: np.ndarray, scale: float, offset: float) -> Column:
    column = Column(scale, offset)
    for i, v in enumerate(values.tolist()):
        column.buffer.append(v)
        if (i + 1) % CHUNK == 0:
            column.flush()
    return column


def _bits(a: np.ndarray) -> np.ndarray:
    return np.asarray(a, dtype=np.float64).view(np.int64)


def test_scaled_values_come_back_bit_for_bit_from_two_bytes_each() -> None:
    rng = np.random.default_rng(7)
    scale, offset = 0.01, -50.0
    raw = rng.integers(-30000, 30000, size=3 * CHUNK + 123)
    values = np.array([int(r) * scale + offset for r in raw])  # as the codec decodes them
    column = _filled(values, scale, offset)
    assert np.array_equal(_bits(column.values()), _bits(values))
    column.flush()
    assert column.nbytes() == 2 * len(values)  # int16, not 8-byte floats


def test_counters_take_one_byte_unsigned_16_bit_two_and_wide_raws_four() -> None:
    counters = np.arange(2 * CHUNK, dtype=float) % 16
    bytes_ = np.arange(2 * CHUNK, dtype=float) % 256  # an unsigned 8-bit raw
    speeds = 38_000 + np.arange(2 * CHUNK, dtype=float) % 5000  # an unsigned 16-bit raw
    wide = np.arange(2 * CHUNK, dtype=float) * 40000.0
    for values, size in ((counters, 1), (bytes_, 1), (speeds, 2), (wide, 4)):
        column = _filled(values, 1.0, 0.0)
        assert np.array_equal(_bits(column.values()), _bits(values))
        assert column.nbytes() == size * len(values)


def test_values_off_the_grid_nan_and_negative_zero_are_kept_exactly() -> None:
    rng = np.random.default_rng(3)
    grid = np.arange(CHUNK, dtype=float) * 0.1
    off_grid = grid + rng.normal(0.0, 1e-3, CHUNK)
    with_nan = grid.copy()
    with_nan[17] = np.nan
    signed_zero = np.zeros(CHUNK)
    signed_zero[5] = -0.0
    huge = np.full(CHUNK, 1e300)
    values = np.concatenate([grid, off_grid, with_nan, signed_zero, huge])
    column = _filled(values, 0.1, 0.0)
    assert np.array_equal(_bits(column.values()), _bits(values))


def test_a_read_is_a_new_array_and_the_mapping_lists_every_signal() -> None:
    t_s = np.arange(3) * 0.01
    column = _filled(np.array([1.5, 2.5, 3.5]), 0.5, 0.0)
    columns = Columns(t_s, {"Speed": column})
    first = columns["Speed"]
    first[0] = 99.0
    assert columns["Speed"].tolist() == [1.5, 2.5, 3.5]
    assert list(columns) == ["t_s", "Speed"] and len(columns) == 2 and "Speed" in columns
    assert columns["t_s"] is t_s
    assert Column().values().size == 0


def test_a_read_while_appending_loses_nothing() -> None:
    column = Column(0.5, 0.0)
    holder = column.buffer  # as the trace's decoder holds it
    for v in (1.0, 2.0, 3.0):
        holder.append(v)
    assert column.values().tolist() == [1.0, 2.0, 3.0]
    for v in (4.0, 5.0):
        holder.append(v)
    assert column.values().tolist() == [1.0, 2.0, 3.0, 4.0, 5.0]
