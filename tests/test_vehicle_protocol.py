"""Protocol 1.7: TCU_VehicleStatus (the TCU's mass estimate, every 10th step), the ECU's
RevLimitActive and HIL_TruthVehicle.TrueMass, from the firmware's outputs to the bus and back."""

from __future__ import annotations

import pytest

from firmware_sim.ecu.firmware import EcuOutputs
from firmware_sim.tcu.io import TcuOutputs
from firmware_sim.values import FaultCode, IdentStatus, QpStatus, TcuState
from firmware_sim.values import TorqueRequestMode as Mode
from hil.node.wiring import IDENT_EVERY_STEPS, SATURATED, ecu_status, tcu_messages, tcu_vehicle
from hil.protocol import Sender
from hil.protocol.messages import EcuEngineStatus, TcuVehicleStatus


def _outputs(**mass) -> TcuOutputs:
    return TcuOutputs(
        TcuState.LAUNCH, 5.1, 40.0, 60.0, Mode.OVERRIDE, 39.5, 150.0, 20.0, 4.2,
        IdentStatus.NO_DATA, 0, 0.0, 0, 0, QpStatus.OPTIMAL, 3, 0.0, FaultCode.NONE, False,
        False, False, False, False, **mass,
    )  # fmt: skip


def test_the_dbc_has_the_vehicle_status_and_the_rev_limiter_bit(protocol) -> None:
    assert protocol.version >= "clutch-hil 1.7"
    spec = protocol.spec("TCU_VehicleStatus")
    assert (spec.frame_id, spec.length, spec.cycle_time_s) == (0x403, 8, 0.1)
    assert spec.senders == ("TCU",) and spec.receivers == ()  # logger only
    assert spec.e2e_data_id is None and "TCU_VehicleStatus" not in protocol.secured
    assert "TCU_VehicleStatus" in SATURATED
    db = protocol.database
    status = db.get_message_by_name("ECU_EngineStatus").get_signal_by_name("RevLimitActive")
    assert (status.start, status.length, status.choices[1]) == (15, 1, "Yes")
    truth = db.get_message_by_name("HIL_TruthVehicle").get_signal_by_name("TrueMass")
    assert (truth.start, truth.length, truth.unit) == (52, 12, "kg")
    for sig in db.get_message_by_name("TCU_VehicleStatus").signals:
        assert sig.comment, f"TCU_VehicleStatus.{sig.name} has no CM_"


def test_the_mass_estimate_goes_out_every_10th_step_after_the_learning(protocol) -> None:
    out = _outputs(vehicle_mass_kg=1871.26, vehicle_mass_std_kg=12.34, model_mass_kg=1885.0,
                   mass_windows=300)  # fmt: skip
    assert tcu_vehicle(out) == TcuVehicleStatus(1871.26, 12.34, 1885.0, 300 % 256)
    names = [m.NAME for m in tcu_messages(out, 3 * IDENT_EVERY_STEPS, 100.0, 0)]
    assert names[-3:] == ["TCU_IdentStatus", "TCU_LearnStatus", "TCU_VehicleStatus"]
    assert "TCU_VehicleStatus" not in [m.NAME for m in tcu_messages(out, 31, 100.0, 0)]
    frame = Sender(protocol).message(tcu_vehicle(out))
    back = protocol.decode(frame.arbitration_id, bytes(frame.data)).message
    assert back.mass_estimate_kg == pytest.approx(1871.3) and back.mass_std_kg == pytest.approx(
        12.3
    )
    assert back.model_mass_kg == 1885.0 and back.mass_windows == 44


def test_rev_limit_active_reaches_the_bus(protocol) -> None:
    for active in (False, True):
        status = ecu_status(EcuOutputs(250.0, 592.0, 40.0, False, False, 250.0, True, active))
        frame = Sender(protocol).message(status)
        back = protocol.decode(frame.arbitration_id, bytes(frame.data)).message
        assert isinstance(back, EcuEngineStatus) and back.rev_limit_active is active
