"""Protocol 1.6: TCU_LearnStatus (the TCU's standstill learning, every 10th step) and
HIL_TruthVehicle (the plant's true position, whether the wheel is held, the driver's phase and
the true friction scale), from the firmware's outputs and the plant's truth to the bus."""

from __future__ import annotations

import numpy as np
import pytest

from firmware_sim.tcu.clutch_map import ClutchMapParams
from firmware_sim.tcu.io import TcuOutputs
from firmware_sim.values import FaultCode, IdentStatus, LearnState, QpStatus, TcuState
from firmware_sim.values import TorqueRequestMode as Mode
from hil.node.wiring import (
    IDENT_EVERY_STEPS,
    SATURATED,
    tcu_learn,
    tcu_messages,
    truth_vehicle_frame,
)
from hil.plant.params import NOMINAL_FRICTION_MU, ClutchParams, DriverParams, PlantParams
from hil.plant.plant import Plant, PlantInputs
from hil.protocol import Sender
from hil.protocol.messages import HilTruthVehicle, TcuLearnStatus
from hil.protocol.values import DriverPhase


def _outputs(**learning) -> TcuOutputs:
    return TcuOutputs(
        TcuState.LEARNING, 3.9, 0.0, 0.0, Mode.NONE, 1.5, 83.8, 0.0, 4.2, IdentStatus.NO_DATA,
        0, 0.0, 0, 0, QpStatus.NOT_RUN, 0, 0.0, FaultCode.NONE, False, False, False, False,
        False, **learning,
    )  # fmt: skip


def test_the_dbc_has_the_learning_state_the_drag_code_and_the_new_messages(protocol) -> None:
    assert protocol.version >= "clutch-hil 1.7"
    learn, truth = protocol.spec("TCU_LearnStatus"), protocol.spec("HIL_TruthVehicle")
    assert (learn.frame_id, learn.length, learn.cycle_time_s) == (0x402, 8, 0.1)
    assert (truth.frame_id, truth.length, truth.cycle_time_s) == (0x7F3, 8, 0.01)
    assert learn.senders == ("TCU",) and truth.senders == ("PLANT",)
    assert learn.receivers == truth.receivers == ()  # logger only: no firmware reads them
    assert learn.e2e_data_id is None and truth.e2e_data_id is None
    assert "TCU_LearnStatus" not in protocol.secured and "HIL_TruthVehicle" not in protocol.secured
    assert {"TCU_LearnStatus", "HIL_TruthVehicle"} <= SATURATED
    db = protocol.database
    state = db.get_message_by_name("TCU_ClutchCmd").get_signal_by_name("TcuState")
    assert (state.maximum, state.choices[6]) == (6, "Learning")
    code = db.get_message_by_name("TCU_Diag").get_signal_by_name("FaultCode")
    assert (code.maximum, code.choices[9]) == (9, "Drag")
    for message in ("TCU_LearnStatus", "HIL_TruthVehicle"):
        for sig in db.get_message_by_name(message).signals:
            assert sig.comment, f"{message}.{sig.name} has no CM_"


def test_learn_status_carries_the_tcu_outputs_every_10th_step_after_ident_status() -> None:
    out = _outputs(
        learn_state=LearnState.LEARNED,
        kisspoint_used_mm=4.237,
        friction_scale=0.812,
        kisspoint_std_mm=0.004,
        learn_count=257,
    )
    assert tcu_learn(out) == TcuLearnStatus(LearnState.LEARNED, 4.237, 0.812, 0.004, 1)
    names = [m.NAME for m in tcu_messages(out, 2 * IDENT_EVERY_STEPS, 100.0, 0)]
    assert names[-3:] == ["TCU_IdentStatus", "TCU_LearnStatus", "TCU_VehicleStatus"]
    assert "TCU_LearnStatus" not in [m.NAME for m in tcu_messages(out, 21, 100.0, 0)]


def test_learn_status_round_trips_on_the_bus(protocol) -> None:
    sent = TcuLearnStatus(LearnState.DRAG, 3.502, 1.203, 0.017, 12)
    frame = Sender(protocol).message(sent)
    back = protocol.decode(frame.arbitration_id, bytes(frame.data)).message
    assert back.learn_state is LearnState.DRAG and back.learn_count == 12
    for name in ("kisspoint_used_mm", "friction_scale", "kisspoint_std_mm"):
        assert getattr(back, name) == pytest.approx(getattr(sent, name), abs=5e-4), name


def _plant_steps(params: PlantParams, frames: int, cmd_mm) -> list:
    plant = Plant(params, seed=3)
    out = [plant.sample()]
    for k in range(frames):
        plant.advance(PlantInputs(40.0, float(cmd_mm(k))))
        out.append(plant.sample())
    return out


def test_true_position_is_the_trapezoid_integral_of_the_wheel_speed_and_held_stands() -> None:
    params = PlantParams(driver=DriverParams(launch_time_s=0.5))
    # the bearing closes once the driver asks to go: the car moves off from a held wheel
    samples = _plant_steps(params, 300, lambda k: 0.0 if k < 60 else min(7.0, 4.0 + 0.05 * k))
    truth = [s.truth for s in samples]
    rw, dt = params.vehicle.wheel_radius_m, params.frame_s
    v = np.array([rw * t.wheel_speed_rad_s for t in truth])
    want = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * dt)])
    got = np.array([t.position_m for t in truth])
    assert np.allclose(got, want, rtol=0, atol=1e-9)
    held = np.array([t.wheel_held for t in truth])
    assert held[5:50].all() and not held[-1]  # held by the brake, then it drives off
    assert np.all(np.diff(got)[4:49] == 0.0)  # a held wheel does not move
    assert got[-1] > 1.0
    frame = truth_vehicle_frame(truth[-1])
    assert frame == HilTruthVehicle(got[-1], False, truth[-1].driver_phase, 1.0, 1450)
    assert frame.driver_phase is DriverPhase.LAUNCH


def test_true_friction_scale_is_the_plant_mu_over_the_tcu_nominal(protocol) -> None:
    assert NOMINAL_FRICTION_MU == ClutchMapParams().mu == 0.40
    params = PlantParams(clutch=ClutchParams(mu=0.32, mu_sat_min=0.2))
    (sample,) = _plant_steps(params, 0, lambda k: 0.0)
    assert sample.truth.friction_scale == pytest.approx(0.8)
    frame = Sender(protocol).message(truth_vehicle_frame(sample.truth))
    back = protocol.decode(frame.arbitration_id, bytes(frame.data)).message
    assert back.true_friction_scale == pytest.approx(0.8) and back.true_position_m == 0.0


def test_the_truth_vehicle_frame_saturates_at_its_range(protocol) -> None:
    """A logger frame is limited to its DBC range (SATURATED), as HIL_Truth is."""
    big = HilTruthVehicle(3e6, True, DriverPhase.WAIT, 5.0, 9000)
    codec = protocol.codec_of(big)
    back = codec.decode(codec.encode_message(big, 0, saturate=True))[0]
    assert back.true_position_m == pytest.approx(2e6) and back.true_friction_scale == 4.095
    assert back.wheel_held is True and back.driver_phase is DriverPhase.WAIT
