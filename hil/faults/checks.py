"""The fault grammar's tables (kinds, keys, sensors, modes) and `check_fault`: a parsed fault
checked against its kind and the DBC (messages, senders, receivers, signals)."""

from __future__ import annotations

import itertools
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

from hil.errors import UsageError
from hil.protocol import Protocol
from hil.protocol.codec import MessageCodec
from hil.protocol.dbc import MessageSpec
from hil.protocol.roles import ROLE_NAMES, Role
from hil.protocol.timebase import TICK

if TYPE_CHECKING:
    import can

    from hil.faults.spec import FaultSpec


class FaultError(UsageError, ValueError):
    """A fault that cannot be parsed or does not fit the protocol; the message names the key."""


NODES = ROLE_NAMES
KILLABLE = ("ecu", "tcu")
#: The plant's sensors a `sensor` fault can act on: (message, field of the typed message).
SENSORS = {
    "crank_speed": ("PLANT_Crank", "crank_speed_rad_s"),
    "clutch_speed": ("PLANT_Driveline", "clutch_speed_rad_s"),
    "wheel_speed": ("PLANT_Driveline", "wheel_speed_rad_s"),
    "throwout_position": ("PLANT_Driveline", "throwout_pos_meas_mm"),
    "vehicle_speed": ("PLANT_Vehicle", "vehicle_speed_m_s"),
    "load_torque": ("PLANT_Vehicle", "load_torque_nm"),
    "road_slope": ("PLANT_Vehicle", "road_slope_rad"),
}
CLOCK_MESSAGES = (TICK, "HIL_LogAck")
"""The rig's clock and the recorder's acknowledgement: never a fault's message."""
FORGING = ("spoof", "replay")
"""The kinds that forge frames from outside: they may forge the clock's too (a keyless tick or
acknowledgement is counted and changes nothing)."""
MAX_RATE_HZ = 100_000.0
"""Above a classic CAN bus's capacity (~8 kframes/s at 500 kbit/s) by far: a typo."""

COMMON = ("start_s", "duration_s", "seed")
#: kind -> (required keys, optional keys) besides the common ones.
KINDS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "drop": (("rate",), ("target", "message")),
    "blackout": (("message",), ()),
    "delay": (("delay_s",), ("target", "message")),
    "corrupt_crc": (("message",), ("rate",)),
    "freeze_counter": (("message",), ()),
    "stuck_signal": (("signal", "value"), ()),
    "sensor": (("sensor", "mode"), ("value",)),
    "actuator": (("mode",), ("value",)),
    "spoof": (("message", "signals"), ("rate_hz",)),
    "replay": (("log", "message"), ("rate_hz",)),
    "flood": (("id",), ("rate_hz", "dlc")),
    "error_frames": (("rate_hz",), ()),
    "kill": (("node",), ()),
    "restart": (("node", "duration_s"), ()),
    "kiss_shift": (("delta_mm",), ()),
}
RANDOM_KINDS = ("drop", "corrupt_crc")
"""Kinds that draw random numbers (a seed matters)."""
MODES = {"sensor": ("lost", "offset", "stuck"), "actuator": ("stuck", "slow")}
RIG_SENDERS = tuple(r.node for r in Role)


def _require(ok: bool, text: str) -> None:
    if not ok:
        raise FaultError(text)


def _in_range(
    spec: FaultSpec, key: str, low: float, high: float, *, open_low: bool = False
) -> None:
    v = getattr(spec, key)
    if v is None:
        return
    ok = (low < v if open_low else low <= v) and v <= high
    bracket = "(" if open_low else "["
    _require(ok, f"{spec.kind}: {key}={v:g} must be in {bracket}{low:g}, {high:g}]")


def _message(spec: FaultSpec, protocol: Protocol, key: str = "message") -> MessageSpec:
    name = getattr(spec, key) if key == "message" else key
    if name not in protocol.specs:
        raise FaultError(
            f"{spec.kind}: message={name!r} is not in the DBC "
            f"(messages: {', '.join(sorted(protocol.specs))})"
        )
    authentic = protocol.spec(name).authentic_id
    authentic_spec = protocol.spec_by_id(authentic) if authentic is not None else None
    of = authentic_spec.name if authentic_spec is not None else None
    _require(
        (name not in CLOCK_MESSAGES and of not in CLOCK_MESSAGES) or spec.kind in FORGING,
        f"{spec.kind}: message={name} is the rig's clock, not a fault's message (only forged: "
        f"{', '.join(FORGING)})",
    )
    _require(
        of is None,
        f"{spec.kind}: message={name} is the SecOC crypto PDU of {of}: a fault of {of} acts "
        "on both (name the message)",
    )
    return protocol.spec(name)


def check_fault(spec: FaultSpec, protocol: Protocol) -> None:
    """`FaultError` naming the key of the first value that does not fit."""
    kind = spec.kind
    _in_range(spec, "start_s", 0.0, 86_400.0)
    _in_range(spec, "duration_s", 0.0, 86_400.0, open_low=True)
    _in_range(spec, "seed", 0, 2**32 - 1)
    _in_range(spec, "rate", 0.0, 1.0)
    _in_range(spec, "delay_s", 0.0, 10.0, open_low=True)
    _in_range(spec, "rate_hz", 0.0, MAX_RATE_HZ, open_low=True)
    if spec.target is not None:
        _require(
            spec.target in NODES,
            f"{kind}: target={spec.target!r} must be one of {', '.join(NODES)}",
        )
    if spec.node is not None:
        _require(
            spec.node in KILLABLE,
            f"{kind}: node={spec.node!r} must be one of {', '.join(KILLABLE)} (the plant is the "
            "rig's master: its death is a failure of the rig, not a fault)",
        )
    if spec.mode is not None:
        _require(
            spec.mode in MODES[kind],
            f"{kind}: mode={spec.mode!r} must be one of {', '.join(MODES[kind])}",
        )
    _CHECKS.get(kind, lambda s, p: None)(spec, protocol)


def _delivery(spec: FaultSpec, protocol: Protocol) -> None:
    if spec.message is None and spec.target is None:
        raise FaultError(f"{spec.kind}: give target=ecu|tcu|plant and/or message=NAME")
    if spec.message is not None:
        msg = _message(spec, protocol)
        if spec.target is not None:
            _require(
                spec.target.upper() in msg.receivers,
                f"{spec.kind}: message={msg.name} does not reach target={spec.target} "
                f"(its receivers: {', '.join(msg.receivers) or 'none'})",
            )
        else:
            _require(
                bool(set(msg.receivers) & set(RIG_SENDERS)),
                f"{spec.kind}: message={msg.name} has no receiving node",
            )


def _sender_side(spec: FaultSpec, protocol: Protocol) -> None:
    name = spec.message if spec.message is not None else str(spec.signal).partition(".")[0]
    msg = _message(spec, protocol, "message" if spec.message is not None else name)
    _require(
        bool(set(msg.senders) & set(RIG_SENDERS)),
        f"{spec.kind}: message={msg.name} is not sent by a node of the rig",
    )
    if spec.kind in ("corrupt_crc", "freeze_counter"):
        _require(
            msg.e2e_data_id is not None,
            f"{spec.kind}: message={msg.name} has no E2E protection (no CRC, no counter)",
        )


def _stuck_signal(spec: FaultSpec, protocol: Protocol) -> None:
    name, dot, signal = str(spec.signal).partition(".")
    _require(bool(dot and signal), f"stuck_signal: signal={spec.signal!r} must be MESSAGE.Signal")
    _sender_side(spec, protocol)
    codec = protocol.codec(name)
    _require(
        signal in codec.signal_names,
        f"stuck_signal: signal={spec.signal!r}: {name} has no signal {signal!r} "
        f"(signals: {', '.join(codec.signal_names)})",
    )
    if spec.value is not None:
        _within_dbc(codec, signal, float(spec.value), f"stuck_signal: signal={name}")


def _sensor(spec: FaultSpec, protocol: Protocol) -> None:  # noqa: ARG001
    _require(
        spec.sensor in SENSORS,
        f"sensor: sensor={spec.sensor!r} must be one of {', '.join(SENSORS)}",
    )
    if spec.mode == "offset":
        _require(
            spec.value is not None,
            "sensor: mode=offset needs value=X (the offset, in the sensor's unit)",
        )
    if spec.mode == "lost":
        message = SENSORS[str(spec.sensor)][0]
        _require(
            message == "PLANT_Crank",
            f"sensor: mode=lost needs a sensor with a frame of its own (crank_speed); "
            f"{spec.sensor} shares {message}: use blackout:message={message} or mode=stuck",
        )


def _actuator(spec: FaultSpec, protocol: Protocol) -> None:  # noqa: ARG001
    if spec.mode == "slow":
        _require(
            spec.value is not None, "actuator: mode=slow needs value=X (the time-constant factor)"
        )
        _in_range(spec, "value", 1.0, 1000.0)
    elif spec.value is not None:
        _in_range(spec, "value", 0.0, 10.0)


def _spoof(spec: FaultSpec, protocol: Protocol) -> None:
    msg = _message(spec, protocol)
    codec = protocol.codec(msg.name)
    given = {}
    for item in str(spec.signals).split(";"):
        name, eq, value = item.partition("=")
        _require(bool(eq), f"spoof: signals={spec.signals!r}: {item!r} is not Signal=value")
        _require(
            name.strip() in codec.signal_names,
            f"spoof: signals: {msg.name} has no signal {name.strip()!r} (signals: {', '.join(codec.signal_names)})",
        )
        try:
            given[name.strip()] = float(value)
        except ValueError:
            raise FaultError(f"spoof: signals: {item!r}: the value is not a number") from None
        _within_dbc(codec, name.strip(), given[name.strip()], f"spoof: signals: {msg.name}")


def _within_dbc(codec: MessageCodec, signal: str, value: float, where: str) -> None:
    """A value a fault puts on the wire lies in its signal's DBC range (it is refused, not
    clamped: the frame would not carry what the fault names)."""
    layout = codec.layouts[codec.signal_names.index(signal)]
    lo, hi = layout.encode_limits
    _require(
        lo <= value <= hi,
        f"{where}.{signal}={value:g} is outside its DBC range "
        f"[{layout.minimum:g}, {layout.maximum:g}]",
    )


REPLAY_CHECKED_FRAMES = 100
"""A replay's log must decode as a CAN log over its first frames (checked at load)."""


def replay_frames(spec: FaultSpec) -> Iterator[can.Message]:
    """The frames of a replay's log, by python-can's reader of its format; `FaultError` naming
    the log for any reader's error (not a CAN log)."""
    import can  # noqa: PLC0415  (python-can's readers: one per log format)

    from hil import enable_mf4  # noqa: PLC0415

    try:
        if str(spec.log).lower().endswith(".mf4"):
            enable_mf4()  # python-can's MF4 reader with asammdf (deferred: `hil.enable_mf4`)
        with can.LogReader(str(Path(str(spec.log)))) as reader:
            yield from reader
    except Exception as exc:  # noqa: BLE001  (any reader's error: not a CAN log)
        raise FaultError(
            f"replay: log={spec.log!r}: not a CAN log python-can reads: {exc}"
        ) from None


def _replay(spec: FaultSpec, protocol: Protocol) -> None:
    _message(spec, protocol)
    path = Path(str(spec.log))
    where = f"replay: log={spec.log!r}"
    _require(path.exists(), f"{where}: no such file")
    _require(path.is_file(), f"{where}: not a regular file")
    n = sum(1 for _ in itertools.islice(replay_frames(spec), REPLAY_CHECKED_FRAMES))
    _require(n > 0, f"{where}: holds no CAN frame")


def _flood(spec: FaultSpec, protocol: Protocol) -> None:  # noqa: ARG001
    _in_range(spec, "id", 0, 0x7FF)
    _in_range(spec, "dlc", 0, 8)


def _process(spec: FaultSpec, protocol: Protocol) -> None:  # noqa: ARG001
    return None


#: The widest a kiss point ranges (`ClutchParams.kiss_point_mm`); the scenario's clutch bounds
#: the shifted kiss point further (`hil.faults.plant.check_plant_faults`).
KISS_SHIFT_MAX_MM = 50.0


def _kiss_shift(spec: FaultSpec, protocol: Protocol) -> None:  # noqa: ARG001
    _in_range(spec, "delta_mm", -KISS_SHIFT_MAX_MM, KISS_SHIFT_MAX_MM)


_CHECKS = {
    "drop": _delivery,
    "delay": _delivery,
    "blackout": lambda s, p: _sender_side(s, p),
    "corrupt_crc": _sender_side,
    "freeze_counter": _sender_side,
    "stuck_signal": _stuck_signal,
    "sensor": _sensor,
    "actuator": _actuator,
    "spoof": _spoof,
    "replay": _replay,
    "flood": _flood,
    "kill": _process,
    "restart": _process,
    "kiss_shift": _kiss_shift,
}
