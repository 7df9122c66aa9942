"""Typed messages checked against the DBC when the protocol loads.

Every DBC message has its class in `hil.protocol.messages.MESSAGE_TYPES` and every class a message;
every signal except CRC and AliveCounter of a protected message and the SecOC signals
(Freshness, Mac, Epoch) has exactly one field and every
field a signal; the field's type fits the signal: 1 bit -> ``bool``, a value table -> an
``IntEnum`` with the same values and names (``LockUp`` = ``LOCKUP``), an unscaled integer ->
``int``, a scaled value -> ``float``; a signal with a unit has it as the field name's suffix
(``Nm`` -> ``_nm``). A mismatch raises `MessageTypeError` naming the message and the signal;
a DBC of another protocol version is read back with `bind_all(..., lenient=True)`.
"""

from __future__ import annotations

import dataclasses
import typing
from enum import IntEnum
from typing import Any

from cantools.database.can import Database, Message, Signal

from hil.protocol import e2e
from hil.protocol.codec import SignalLayout
from hil.protocol.dbc import MessageSpec
from hil.protocol.errors import MessageTypeError
from hil.protocol.messages import MESSAGE_TYPES, SIGNAL, CanMessage, signal_fields
from hil.protocol.secoc_layout import SECOC_SIGNALS
from hil.protocol.timebase import TICK

#: Field-name suffix of each DBC unit.
UNIT_SUFFIX = {
    "Nm": "_nm",
    "rad/s": "_rad_s",
    "mm": "_mm",
    "m/s": "_m_s",
    "m/s^2": "_m_s2",
    "%": "_pct",
    "rad": "_rad",
    "m": "_m",
    "us": "_us",
    "kg": "_kg",
}


def bind_all(
    database: Database, *, lenient: bool = False
) -> dict[str, tuple[type[CanMessage], tuple[SignalLayout, ...]]]:
    """The typed class and the field layouts of every message of `database`.

    `lenient` (a DBC of another protocol version, e.g. a run folder's copy, read back): a typed
    class without its message is left out, and a message without a class, or whose class does
    not fit it, gets a plain class of its own (`generic_class`: a number per signal, named as
    the signal); ``HIL_Tick``, which places the frames on the steps, must still fit.
    """
    names = {m.name for m in database.messages}
    for extra in sorted(set(MESSAGE_TYPES) - names):
        if lenient:
            continue
        raise MessageTypeError(
            extra, None, f"typed class {MESSAGE_TYPES[extra].__name__} has no message in the DBC"
        )
    out = {}
    for message in database.messages:
        cls = MESSAGE_TYPES.get(message.name)
        if cls is None and not lenient:
            raise MessageTypeError(
                message.name, None, "no typed message class in hil.protocol.messages"
            )
        try:
            if cls is None:
                raise MessageTypeError(message.name, None, "no typed message class")
            out[message.name] = (cls, bind(message, cls))
        except MessageTypeError:
            if not lenient or message.name == TICK:
                raise
            generic = generic_class(message)
            out[message.name] = (generic, bind_generic(message, generic))
    return out


def generic_class(message: Message) -> type[CanMessage]:
    """A frozen typed class for `message` of another protocol version: one field per signal
    (the E2E and SecOC signals aside), named as the signal, its raw physical value (a number;
    a value table's entry as its int)."""
    protected = MessageSpec.of(message).e2e_data_id is not None
    fields = [
        (sig.name, float, dataclasses.field(metadata={SIGNAL: sig.name}))
        for sig in message.signals
        if not (protected and sig.name in e2e.E2E_SIGNALS) and sig.name not in SECOC_SIGNALS
    ]
    return dataclasses.make_dataclass(
        f"Generic_{message.name}",
        fields,
        bases=(CanMessage,),
        namespace={"NAME": message.name},
        frozen=True,
        slots=True,
    )


def bind_generic(message: Message, cls: type[CanMessage]) -> tuple[SignalLayout, ...]:
    """The layouts of a `generic_class`: numbers, no value tables."""
    return tuple(
        SignalLayout.of(message, message.get_signal_by_name(sig), field, None)
        for field, sig in signal_fields(cls)
    )


def bind(message: Message, cls: type[CanMessage]) -> tuple[SignalLayout, ...]:
    """The layouts of `cls`'s fields (in field order), checked against `message`."""
    name = message.name
    protected = MessageSpec.of(message).e2e_data_id is not None
    if protected:
        e2e.check_layout(message)
    dbc = {
        s.name: s
        for s in message.signals
        if not (protected and s.name in e2e.E2E_SIGNALS) and s.name not in SECOC_SIGNALS
    }
    try:
        fields = signal_fields(cls)
        hints = typing.get_type_hints(cls)
    except (TypeError, NameError) as exc:
        raise MessageTypeError(name, None, f"class {cls.__name__}: {exc}") from None
    layouts, seen = [], set()
    for field, sig_name in fields:
        if (protected and sig_name in e2e.E2E_SIGNALS) or sig_name in SECOC_SIGNALS:
            raise MessageTypeError(
                name,
                sig_name,
                f"{cls.__name__}.{field}: set by the protocol (E2E, SecOC), not a field",
            )
        sig = dbc.get(sig_name)
        if sig is None:
            raise MessageTypeError(
                name, sig_name, f"{cls.__name__}.{field} names no signal of the DBC message"
            )
        if sig_name in seen:
            raise MessageTypeError(name, sig_name, f"two fields of {cls.__name__} carry it")
        seen.add(sig_name)
        table = _check_type(name, sig, f"{cls.__name__}.{field}", hints[field])
        _check_unit(name, sig, field)
        layouts.append(SignalLayout.of(message, sig, field, table))
    for sig_name in dbc:
        if sig_name not in seen:
            raise MessageTypeError(name, sig_name, f"no field of {cls.__name__} carries it")
    return tuple(layouts)


def _kind(sig: Signal) -> str:
    identity = sig.scale == 1 and sig.offset == 0
    if sig.length == 1 and identity:
        return "bool"
    if sig.choices and identity:
        return "enum"
    if identity:
        return "int"
    return "float"


def _check_type(message: str, sig: Signal, where: str, hint: Any) -> tuple[Any, ...] | None:
    """The decode table of the field (raw -> bool or member) or None for a number."""
    kind = _kind(sig)
    if kind == "bool" and hint is bool:
        return (False, True)
    if kind == "enum" and isinstance(hint, type) and issubclass(hint, IntEnum):
        _check_enum(message, sig, hint)
        by_value = {m.value: m for m in hint}
        return tuple(by_value.get(i) for i in range(int(_range(message, sig)[1]) + 1))
    if (kind == "int" and hint is int) or (kind == "float" and hint is float):
        return None
    need = {
        "bool": "bool (1 bit)",
        "enum": "an IntEnum (value table)",
        "int": "int (unscaled integer)",
        "float": f"float (scale {sig.scale}, offset {sig.offset})",
    }[kind]
    got = getattr(hint, "__name__", repr(hint))
    raise MessageTypeError(message, sig.name, f"{where} is {got}, the signal needs {need}")


def normalised(name: str) -> str:
    """``LOCK_UP``, ``LockUp`` and ``lockup`` alike."""
    return name.replace("_", "").lower()


def _range(message: str, sig: Signal) -> tuple[float, float]:
    """The signal's DBC range; a signal without one is refused (as `SignalLayout.of` does)."""
    if sig.minimum is None or sig.maximum is None:
        raise MessageTypeError(message, sig.name, "no range [min|max]")
    return sig.minimum, sig.maximum


def _check_enum(message: str, sig: Signal, enum: type[IntEnum]) -> None:
    assert sig.choices is not None  # an enumeration's signal has a value table (`_kind`)
    table = {int(k): str(v) for k, v in sig.choices.items()}
    members = {m.value: m.name for m in enum}
    if set(table) != set(members) or any(
        normalised(members[k]) != normalised(v) for k, v in table.items()
    ):
        raise MessageTypeError(
            message,
            sig.name,
            f"value table {table} differs from {enum.__name__} {members}",
        )
    low, high = _range(message, sig)
    if low < 0 or set(range(int(low), int(high) + 1)) - set(table):
        raise MessageTypeError(
            message,
            sig.name,
            f"range [{sig.minimum}, {sig.maximum}] not covered by the value table {table}",
        )


def _check_unit(message: str, sig: Signal, field: str) -> None:
    if not sig.unit:
        return
    suffix = UNIT_SUFFIX.get(sig.unit)
    if suffix is None:
        raise MessageTypeError(message, sig.name, f"unit {sig.unit!r} has no field-name suffix")
    if not field.endswith(suffix):
        raise MessageTypeError(
            message, sig.name, f"field {field} must end in {suffix} (unit {sig.unit})"
        )
