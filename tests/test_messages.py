"""Typed messages and value tables against the DBC: every enumeration of the firmware and the
plant equals its VAL_ table; a typed class that does not fit its DBC message stops the
protocol from loading, with an error naming the message and the signal."""

from __future__ import annotations

import re
from enum import IntEnum
from pathlib import Path

import pytest

from firmware_sim.values import (
    FaultCode,
    IdentStatus,
    LearnState,
    QpStatus,
    TcuState,
    TorqueRequestMode,
)
from hil.protocol import DbcError, MessageTypeError, Protocol, Sender
from hil.protocol.dbc import default_dbc_path
from hil.protocol.messages import MESSAGE_TYPES, TcuClutchCmd, as_signals
from hil.protocol.values import ClutchState, DriverPhase, JoinNode, RunState

ENUMS: list[tuple[type[IntEnum], str, str]] = [
    (TcuState, "TCU_ClutchCmd", "TcuState"),
    (TorqueRequestMode, "TCU_EngineTorqueReq", "RequestMode"),
    (QpStatus, "TCU_Diag", "QpStatus"),
    (IdentStatus, "TCU_IdentStatus", "IdentStatus"),
    (FaultCode, "TCU_Diag", "FaultCode"),
    (ClutchState, "HIL_Truth", "ClutchState"),
    (RunState, "HIL_Tick", "RunState"),
    (LearnState, "TCU_LearnStatus", "LearnState"),
    (DriverPhase, "HIL_TruthVehicle", "DriverPhase"),
    (JoinNode, "HIL_EpochAnswer", "Node"),
]


def _words(name: str) -> str:
    return name.replace("_", "").lower()


@pytest.mark.parametrize(
    ("enum", "message", "signal"), ENUMS, ids=lambda x: getattr(x, "__name__", x)
)
def test_every_enumeration_equals_its_dbc_value_table(protocol, enum, message, signal) -> None:
    sig = protocol.database.get_message_by_name(message).get_signal_by_name(signal)
    table = {int(k): str(v) for k, v in (sig.choices or {}).items()}
    members = {m.value: m.name for m in enum}
    assert table.keys() == members.keys(), f"{message}.{signal}: {table} vs {enum.__name__}"
    for value, name in table.items():
        assert _words(name) == _words(members[value]), (
            f"{message}.{signal} {value}: {name} vs {members[value]}"
        )
    assert (sig.minimum, sig.maximum) == (min(table), max(table))


def test_every_enumerated_signal_of_the_dbc_has_a_checked_enumeration(protocol) -> None:
    covered = {(m, s) for _, m, s in ENUMS}
    for message in protocol.database.messages:
        for sig in message.signals:
            if sig.choices and sig.length > 1:
                assert (message.name, sig.name) in covered, f"{message.name}.{sig.name}"


def test_typed_messages_round_trip_with_their_types(protocol) -> None:
    sender = Sender(protocol)
    cmd = TcuClutchCmd(state=TcuState.LOCKUP, throwout_pos_cmd_mm=4.2)
    decoded = protocol.decode(protocol.spec("TCU_ClutchCmd").frame_id, sender.message(cmd).data)
    assert decoded.message == TcuClutchCmd(TcuState.LOCKUP, 4.2)
    assert decoded.message.state is TcuState.LOCKUP and decoded.counter == 0
    assert decoded.signals == {"TcuState": 2, "ThrowoutPosCmd": 4.2}
    assert set(MESSAGE_TYPES) == set(protocol.specs)
    for name, cls in MESSAGE_TYPES.items():
        spec = protocol.spec(name)
        assert cls.__dataclass_params__.frozen and "__slots__" in cls.__dict__, name
        assert protocol.message_type(name) is cls and spec.name == cls.NAME
    with pytest.raises(AttributeError):
        cmd.state = TcuState.IDLE  # type: ignore[misc]
    assert as_signals(cmd) == {"TcuState": 2, "ThrowoutPosCmd": 4.2}


def _dbc_with(tmp_path: Path, old: str, new: str, count: int = 1) -> Path:
    text = default_dbc_path().read_text()
    changed, n = re.subn(old, new, text, count=count)
    assert n == count, f"pattern {old!r} not in the DBC"
    path = tmp_path / "changed.dbc"
    path.write_text(changed)
    return path


@pytest.mark.parametrize(
    ("old", "new", "message", "signal", "what"),
    [
        # a renamed signal: the field names a signal that is gone, the new one has no field
        (
            r"SG_ EngineSpeed :",
            "SG_ EngineSpd :",
            "ECU_EngineStatus",
            "EngineSpeed",
            "names no signal",
        ),
        # a count scaled: an int field for a float signal
        (
            r"SG_ Iterations : 16\|8@1\+ \(1,0\)",
            "SG_ Iterations : 16|8@1+ (0.5,0)",
            "TCU_IdentStatus",
            "Iterations",
            "is int",
        ),
        # a 1-bit flag widened: a bool field for a 2-bit integer
        (
            r"SG_ LaunchRequest : 12\|1@1\+",
            "SG_ LaunchRequest : 12|2@1+",
            "DRIVER_Input",
            "LaunchRequest",
            "is bool",
        ),
        # a value table renamed
        (r'2 "LockUp"', '2 "Locked"', "TCU_ClutchCmd", "TcuState", "differs from TcuState"),
        # a value table dropped: an IntEnum field for a plain integer
        (r"VAL_ 1025 QpStatus [^;]*;", "", "TCU_Diag", "QpStatus", "is QpStatus"),
        # a unit changed: the field's suffix no longer says it
        (
            r'\(0\.01,0\) \[0\|650\] "rad/s" TCU,PLANT',
            '(0.01,0) [0|650] "rpm" TCU,PLANT',
            "ECU_EngineStatus",
            "EngineSpeed",
            "unit",
        ),
        # a signal added: no field carries it
        (
            r"(BO_ 1027 TCU_VehicleStatus: 8 TCU\n)",
            r'\1 SG_ Spare : 56|1@1+ (1,0) [0|1] "" Vector__XXX\n',
            "TCU_VehicleStatus",
            "Spare",
            "no field",
        ),
    ],
)
def test_a_dbc_that_does_not_fit_the_typed_messages_fails_at_load(
    tmp_path, old, new, message, signal, what
) -> None:
    with pytest.raises(MessageTypeError, match=what) as err:
        Protocol(_dbc_with(tmp_path, old, new))
    assert (err.value.message, err.value.signal) == (message, signal)
    assert f"{message}.{signal}" in str(err.value)


def test_a_message_without_a_class_and_an_unsupported_layout_fail_at_load(tmp_path) -> None:
    extra = 'BO_ 1536 HIL_Extra: 1 PLANT\n SG_ Flag : 0|1@1+ (1,0) [0|1] "" ECU\n\n'
    path = _dbc_with(tmp_path, r"(BO_ 2032 HIL_Truth)", extra + r"\1")
    with pytest.raises(MessageTypeError, match="no typed message class") as err:
        Protocol(path)
    assert err.value.message == "HIL_Extra"
    big_endian = _dbc_with(tmp_path, r"SG_ CrankSpeed : 16\|16@1\+", "SG_ CrankSpeed : 23|16@0+")
    with pytest.raises(DbcError, match="little-endian"):
        Protocol(big_endian)
    moved_crc = _dbc_with(
        tmp_path, r"(BO_ 768 DRIVER_Input: 8 PLANT\n) SG_ CRC : 0\|8", r"\1 SG_ CRC : 40|8"
    )
    with pytest.raises(DbcError, match=r"DRIVER_Input: E2E profile 1 needs signal CRC at 0\|8"):
        Protocol(moved_crc)
