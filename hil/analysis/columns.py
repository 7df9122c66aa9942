"""Signal columns of a trace held compact: each value as the DBC raw integer it was decoded from.

A decoded signal is ``raw * scale + offset`` (`hil.protocol.codec`), so its values can be kept
as the raw integers, in the smallest integer type that holds them (a CRC or a counter in one
byte, a 16-bit speed in two), and given back as the very same floats: ``raw * scale + offset``
again, bit for bit. A trace of an hour holds a million frames of about a hundred signals;
as 8-byte floats that alone is hundreds of MB, as raw values a quarter of it.

Values are buffered as floats and stored in chunks of `CHUNK` values: a chunk is kept raw only
where every value comes back bit for bit (a NaN, a value off the DBC's grid or out of the
integer types keeps its chunk as floats), so the columns are exact whatever they hold.
"""

from __future__ import annotations

from array import array
from collections.abc import Iterator, Mapping

import numpy as np

__all__ = ["CHUNK", "Column", "Columns"]

CHUNK = 8192
"""Values per chunk: the float buffer a column holds at most before it is compacted."""

_INT_TYPES = (np.int8, np.uint8, np.int16, np.uint16, np.int32, np.uint32)
"""Tried in this order: the first that holds a chunk's raw values (a DBC's unsigned 8- and
16-bit signals in one and two bytes)."""


def _compact(values: np.ndarray, scale: float, offset: float) -> np.ndarray:
    """The raw integers of `values` (float64), or `values` where they do not round-trip."""
    with np.errstate(invalid="ignore", over="ignore"):
        raw = np.rint((values - offset) / scale)
    if not np.isfinite(raw).all():
        return values
    low, high = raw.min(), raw.max()
    for kind in _INT_TYPES:
        info = np.iinfo(kind)
        if info.min <= low and high <= info.max:
            packed = raw.astype(kind)
            if np.array_equal(_expand(packed, scale, offset).view(np.int64), values.view(np.int64)):
                return packed
            return values
    return values


def _expand(chunk: np.ndarray, scale: float, offset: float) -> np.ndarray:
    if chunk.dtype == np.float64:
        return chunk
    return chunk.astype(np.float64) * scale + offset


class Column:
    """One signal's values (`append`, then `values`): compact chunks and a float buffer."""

    __slots__ = ("buffer", "chunks", "offset", "scale")

    def __init__(self, scale: float = 1.0, offset: float = 0.0) -> None:
        self.scale, self.offset = float(scale), float(offset)
        self.buffer = array("d")
        self.chunks: list[np.ndarray] = []

    def flush(self) -> None:
        """Compact the buffered values into a chunk; the buffer (the same object: a holder of
        it may go on appending) is emptied."""
        if self.buffer:
            values = np.frombuffer(self.buffer, dtype=np.float64).copy()
            self.chunks.append(_compact(values, self.scale, self.offset))
            del self.buffer[:]

    def values(self) -> np.ndarray:
        """Every value so far, as float64 (a new array)."""
        self.flush()
        if not self.chunks:
            return np.zeros(0)
        parts = [_expand(c, self.scale, self.offset) for c in self.chunks]
        if len(parts) > 1:
            return np.concatenate(parts)
        return parts[0].copy() if parts[0] is self.chunks[0] else parts[0]

    def nbytes(self) -> int:
        return sum(c.nbytes for c in self.chunks) + self.buffer.itemsize * len(self.buffer)


class Columns(Mapping[str, np.ndarray]):
    """One message's signals: ``t_s`` (the shared step times) and each signal's `Column`,
    given back as float64 arrays when read (each read a new array)."""

    def __init__(self, t_s: np.ndarray, columns: Mapping[str, Column]) -> None:
        self._t_s = t_s
        self._columns = dict(columns)

    def __getitem__(self, key: str) -> np.ndarray:
        if key == "t_s":
            return self._t_s
        return self._columns[key].values()

    def __contains__(self, key: object) -> bool:
        return key == "t_s" or key in self._columns

    def __iter__(self) -> Iterator[str]:
        yield "t_s"
        yield from self._columns

    def __len__(self) -> int:
        return 1 + len(self._columns)
