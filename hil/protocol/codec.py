"""A precompiled codec per message: shifts, masks, scale and offset taken from the DBC at load.

Bit-identical to cantools (``Message.encode(strict=True)`` / ``Message.decode``), which stays the
DBC loader and the reference (`tests/test_codec.py` compares both on every message over random
values): raw = round((value - offset) / scale) on encode (Python's round, as cantools), value =
raw * scale + offset on decode; the strict range check of cantools on encode (min/max with a
tolerance of 1e-6 of the scale, skipped for a raw value in the value table); on decode the
receiving node's check, within half a step of the range. Little-endian integer signals only
(what the DBC uses); anything else is refused at load with `DbcError`.

Each message's encode and decode are straight-line Python compiled at load from its layouts
(one statement per signal with the DBC's constants inlined: no per-signal loop, no lookups);
`MessageCodec.source` shows the generated code.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from operator import attrgetter
from typing import Any

from cantools.database.can import Message, Signal
from e2e.p01 import e2e_p01_check

from hil.protocol import e2e
from hil.protocol.dbc import MessageSpec
from hil.protocol.errors import DbcError, EncodeError, FrameError, RejectReason
from hil.protocol.messages import CanMessage


@dataclass(frozen=True)
class SignalLayout:
    """Where one signal sits in the frame and how it is scaled, for one typed field."""

    field: str
    signal: str
    label: str  # "Message.Signal", for errors
    shift: int
    length: int
    signed: bool
    linear: bool  # False: raw value = physical value (scale 1, offset 0)
    scale: float
    offset: float
    minimum: float
    maximum: float
    choices: frozenset[int]
    table: tuple[Any, ...] | None  # raw value -> bool or enumeration member; None: a number

    @classmethod
    def of(
        cls, message: Message, sig: Signal, field: str, table: tuple[Any, ...] | None
    ) -> SignalLayout:
        label = f"{message.name}.{sig.name}"
        if sig.byte_order != "little_endian" or sig.is_float or sig.is_multiplexer:
            raise DbcError(f"{label}: the codec supports little-endian integer signals only")
        if message.is_multiplexed():
            raise DbcError(f"{message.name}: multiplexed messages are not supported")
        if sig.minimum is None or sig.maximum is None:
            raise DbcError(f"{label}: no range [min|max]")
        identity = sig.scale == 1 and sig.offset == 0
        if not identity and float(sig.scale).is_integer() and float(sig.offset).is_integer():
            raise DbcError(f"{label}: integer scale and offset (other than 1, 0) are not supported")
        layout = cls(
            field=field,
            signal=sig.name,
            label=label,
            shift=sig.start,
            length=sig.length,
            signed=sig.is_signed,
            linear=not identity,
            scale=sig.scale,
            offset=sig.offset,
            minimum=sig.minimum,
            maximum=sig.maximum,
            choices=frozenset(int(k) for k in (sig.choices or {})),
            table=table,
        )
        lo, hi = layout.raw_limits
        raws = [layout.raw(layout.minimum), layout.raw(layout.maximum), *layout.choices]
        if min(raws) < lo or max(raws) > hi:
            raise DbcError(
                f"{label}: range [{sig.minimum}, {sig.maximum}] (raw {min(raws)}..{max(raws)})"
                f" does not fit {sig.length} {'signed' if sig.is_signed else 'unsigned'} bits"
            )
        return layout

    @property
    def raw_limits(self) -> tuple[int, int]:
        if self.signed:
            return -(1 << (self.length - 1)), (1 << (self.length - 1)) - 1
        return 0, (1 << self.length) - 1

    @property
    def mask(self) -> int:
        return (1 << self.length) - 1

    def raw(self, value: float) -> int:
        return round((value - self.offset) / self.scale) if self.linear else round(value)

    def physical(self, raw: int) -> float:
        return raw * self.scale + self.offset if self.linear else raw

    @property
    def value_type(self) -> type:
        """The type of the field: ``bool``, its ``IntEnum``, ``int`` or (scaled) ``float``."""
        if self.table is None:
            return float if self.linear else int
        return type(next(v for v in self.table if v is not None))

    def always_within(self, lo: float, hi: float) -> bool:
        """Whether every value of `value_type` lies in [lo, hi] (a bool, an enumeration)."""
        if self.table is None:
            return False
        return all(lo <= v <= hi for v in self.table if v is not None)

    @property
    def encode_limits(self) -> tuple[float, float]:
        """cantools' strict limits: the range widened by 1e-6 of the scale."""
        tol = abs(self.scale) * 1e-6
        return self.minimum - tol, self.maximum + tol

    @property
    def decode_limits(self) -> tuple[float, float]:
        """The receiver's limits: the range widened by half a step."""
        tol = abs(self.scale) / 2
        return self.minimum - tol, self.maximum + tol


def _encode_source(
    spec: MessageSpec, layouts: Sequence[SignalLayout], saturate: bool, typed: bool = False
) -> str:
    """``encode[_saturated](values, counter)``, or with `typed` ``encode_message[_saturated](m,
    counter)``, which reads the values from the typed message's fields (no tuple of them).

    Each signal has a fast path, a value of the field's own type (``float``, ``int``, ``bool``,
    its ``IntEnum``: `SignalLayout.value_type`) within its range, whose raw bits are computed
    inline; any other value (another type, out of the range, NaN, a value-table entry outside
    the range) takes `MessageCodec._raw`, the checks of cantools (and the clipping of
    `saturate`) written out once. Both give the same bits for a value the fast path takes.
    The E2E CRC is `e2e.protect`'s, inline."""
    names = [f"v{i}" for i in range(len(layouts))]
    name = ("encode_message" if typed else "encode") + ("_saturated" if saturate else "")
    lines = [f"def {name}({'m' if typed else 'values'}, counter):"]
    if typed:
        lines.append(f"    {', '.join(names)} = {', '.join(f'm.{s.field}' for s in layouts)}")
    else:
        lines.append(f"    {', '.join(names)}{',' if len(names) == 1 else ''} = values")
    lines.append("    x = 0")
    for i, s in enumerate(layouts):
        v = names[i]
        # saturate: a value within the range needs no clipping; strict: cantools' tolerance
        lo, hi = (s.minimum, s.maximum) if saturate else s.encode_limits
        fast = [f"{v}.__class__ is _c{i}"]
        if not s.always_within(lo, hi):
            fast.append(f"{lo!r} <= {v} <= {hi!r}")
        if s.linear:
            # x - 0 is x for every float: the subtraction goes when the offset is 0
            shifted = f"({v} - {s.offset!r})" if s.offset != 0 else v
            raw = f"(round({shifted} / {s.scale!r}) & {s.mask})"
        else:  # an int, bool or enumeration member is its raw value
            raw = f"({v} & {s.mask})" if s.signed else v
        lines += [
            f"    if {' and '.join(fast)}:",
            f"        x |= {raw} << {s.shift}",
            "    else:",
            f"        x |= _raw({i}, {v}, {saturate}) << {s.shift}",
        ]
    if spec.e2e_data_id is None:
        lines.append(f"    return bytearray(x.to_bytes({spec.length}, 'little'))")
    else:
        lines += [
            f"    if counter.__class__ is not int or not 0 <= counter < {e2e.COUNTER_MODULO}: _bad_counter(counter)",
            f"    data = bytearray((x | counter << {e2e.COUNTER_SHIFT}).to_bytes({spec.length}, 'little'))",
            f"    data[0] = _crc8({e2e.data_id_bytes(spec.e2e_data_id)!r} + data[1:], {e2e.CRC_START}, False) ^ {e2e.CRC_XOR}",
            "    return data",
        ]
    return "\n".join(lines) + "\n"


def _decode_source(spec: MessageSpec, layouts: Sequence[SignalLayout]) -> str:
    n = spec.length
    lines = [
        "def decode(data):",
        f"    if len(data) != {n}: _bad_length(data)",
    ]
    if spec.e2e_data_id is None:
        lines.append("    counter = None")
    else:
        lines += [
            "    if data.__class__ is not bytearray: data = bytearray(data)",
            f"    if not _p01_check(data, {spec.e2e_data_id}): _bad_crc(data)",
            "    counter = data[1] & 15",
        ]
    lines.append("    x = _from_bytes(data, 'little')")
    for i, s in enumerate(layouts):
        v = f"v{i}"
        lines.append(f"    {v} = (x >> {s.shift}) & {s.mask}")
        if s.signed:
            sign = 1 << (s.length - 1)
            lines.append(f"    if {v} & {sign}: {v} -= {sign << 1}")
        if s.linear:
            lines.append(f"    {v} = {v} * {s.scale!r} + {s.offset!r}")
        lo, hi = s.decode_limits
        raw_lo, raw_hi = s.raw_limits
        if not (lo <= s.physical(raw_lo) and s.physical(raw_hi) <= hi):  # else always in range
            lines.append(f"    if not ({lo!r} <= {v} <= {hi!r}): _range_error({i}, {v})")
    lines.append("    m = _new(_cls)")
    for i, s in enumerate(layouts):
        value = f"v{i}" if s.table is None else f"_t{i}[v{i}]"
        lines.append(f"    _set{i}(m, {value})")
    lines.append("    return m, counter")
    return "\n".join(lines) + "\n"


class MessageCodec:
    """Encode, protect, check and decode one message of the DBC (typed as `message_type`)."""

    def __init__(
        self, spec: MessageSpec, message_type: type[CanMessage], layouts: Sequence[SignalLayout]
    ) -> None:
        self.spec = spec
        self.message_type = message_type
        self.layouts = tuple(layouts)
        self.fields = tuple(s.field for s in self.layouts)
        self.signal_names = tuple(s.signal for s in self.layouts)
        getter = attrgetter(*self.fields)
        #: The field values of a typed message, in field order (a tuple).
        self.field_values = getter if len(self.fields) > 1 else (lambda m: (getter(m),))
        self.source = "\n".join(
            (
                _encode_source(spec, self.layouts, saturate=False),
                _encode_source(spec, self.layouts, saturate=True),
                _encode_source(spec, self.layouts, saturate=False, typed=True),
                _encode_source(spec, self.layouts, saturate=True, typed=True),
                _decode_source(spec, self.layouts),
            )
        )
        namespace: dict[str, Any] = {
            "_is_number": _is_number,
            "_not_number": self._not_number,
            "_outside": self._outside,
            "_bad_counter": self._bad_counter,
            "_raw": self._raw,
            "_crc8": e2e.calculate_crc8,  # the C function of `e2e.protect`
            "_bad_length": self._bad_length,
            "_p01_check": e2e_p01_check,
            "_bad_crc": self._bad_crc,
            "_range_error": self._range_error,
            "_new": object.__new__,
            "_from_bytes": int.from_bytes,  # bound once (a classmethod is bound at every use)
            "_cls": message_type,
        }
        for i, s in enumerate(self.layouts):
            namespace[f"_c{i}"] = s.value_type
            namespace[f"_t{i}"] = s.table
            namespace[f"_set{i}"] = message_type.__dict__[s.field].__set__  # the slot itself
        exec(compile(self.source, f"<codec {spec.name}>", "exec"), namespace)  # noqa: S102
        self._encode = (namespace["encode"], namespace["encode_saturated"])
        #: ``(encode_message, encode_message_saturated)(message, counter) -> bytearray``: as
        #: `encode` of the message's field values (`Sender`'s path: no tuple, no length check).
        self.encode_typed = (namespace["encode_message"], namespace["encode_message_saturated"])
        #: ``decode(data) -> (typed message, alive counter or None)``: length, CRC, counter and
        #: ranges checked; raises `FrameError` for a frame to reject.
        self.decode = namespace["decode"]

    # -- encode ---------------------------------------------------------------------------------
    def encode(self, values: Sequence[Any], counter: int = 0, saturate: bool = False) -> bytearray:
        """The frame of physical `values` (field order); E2E messages get `counter` and the CRC.

        Strict like cantools: every value finite and within its DBC range, else `EncodeError`;
        `saturate` limits each value to its range first (sensors and logs, never commands).
        """
        if len(values) != len(self.layouts):
            raise EncodeError(
                f"{self.spec.name}: {len(values)} values for {len(self.layouts)} signals"
            )
        return self._encode[saturate](values, counter)

    def encode_message(
        self, message: CanMessage, counter: int = 0, saturate: bool = False
    ) -> bytearray:
        return self.encode_typed[saturate](message, counter)

    def values_of(self, signals: Mapping[str, Any]) -> list[Any]:
        """Values in field order from DBC signal name -> value; unknown or missing names raise."""
        if len(signals) == len(self.signal_names):  # every signal and no other: no error
            try:
                return [signals[s] for s in self.signal_names]
            except KeyError:
                pass  # one missing, one unknown instead: said below
        name = self.spec.name
        e2e_given = sorted(set(signals) & e2e.E2E_SIGNALS)
        if e2e_given and self.spec.e2e_data_id is not None:
            raise EncodeError(f"{name}: {', '.join(e2e_given)} are set by the E2E protection")
        unknown = sorted(set(signals) - set(self.signal_names))
        if unknown:
            raise EncodeError(f"{name}: unknown signal(s) {', '.join(unknown)}")
        missing = [s for s in self.signal_names if s not in signals]
        if missing:
            raise EncodeError(f"{name}: missing signal(s) {', '.join(missing)}")
        return [signals[s] for s in self.signal_names]

    # -- the slow paths of the generated code ---------------------------------------------------
    def _raw(self, i: int, value: Any, saturate: bool) -> int:
        """The raw bits of signal `i` for a value off the generated fast path: a number (else
        `EncodeError`), clipped to the range with `saturate`, within the range with cantools'
        tolerance unless its raw value is in the value table (`_outside`), then rounded. Another
        real number type (numpy's scalars, `fractions.Fraction`) is taken as the int or float it
        equals (cantools itself fails on numpy's scalars)."""
        s = self.layouts[i]
        if value.__class__ is not float and not _is_number(value):
            if isinstance(value, numbers.Integral):
                value = int(value)
            elif isinstance(value, numbers.Real):
                value = float(value)
            else:
                self._not_number(i, value)
        if saturate:
            lo, hi = s.minimum, s.maximum
            value = lo if value < lo else hi if value > hi else value
        lt, ht = s.encode_limits
        if not (lt <= value <= ht):
            self._outside(i, value)
        return s.raw(value) & s.mask

    def _not_number(self, i: int, value: Any) -> None:
        kind = type(value).__name__
        raise EncodeError(
            f"{self.layouts[i].label}: value {value!r} ({kind}) is not a finite int or float"
        )

    def _outside(self, i: int, value: float) -> None:
        """Outside the range: an error, unless the raw value is in the value table (cantools)."""
        s = self.layouts[i]
        if isinstance(value, float) and not math.isfinite(value):
            self._not_number(i, value)
        try:
            raw = s.raw(value)
        except OverflowError:  # an int beyond every float: outside every range
            raw = None
        if raw not in s.choices:
            raise EncodeError(f"{s.label} = {value} outside [{s.minimum}, {s.maximum}]")

    def _bad_counter(self, counter: Any) -> None:
        raise EncodeError(f"{self.spec.name}: alive counter {counter!r} outside 0..14")

    def _bad_length(self, data: bytes | bytearray) -> None:
        raise FrameError(
            RejectReason.LENGTH,
            self.spec.frame_id,
            f"{self.spec.name} has {len(data)} bytes, expected {self.spec.length}",
        )

    def _bad_crc(self, data: bytearray) -> None:
        """The profile 1 check failed: a CRC mismatch, or the invalid alive counter 15."""
        detail = (
            "alive counter 15 (invalid in E2E profile 1)"
            if e2e.counter_of(data) == e2e.COUNTER_MODULO
            else "CRC-8 mismatch"
        )
        raise FrameError(RejectReason.CRC, self.spec.frame_id, f"{self.spec.name}: {detail}")

    def _range_error(self, i: int, value: float) -> None:
        s = self.layouts[i]
        raise FrameError(
            RejectReason.RANGE,
            self.spec.frame_id,
            f"{s.label} = {value} outside [{s.minimum}, {s.maximum}]",
        )


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float)
