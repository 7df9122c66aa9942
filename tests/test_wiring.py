"""One wiring: the CAN-free closed loop and the node adapters on the bus give the firmware and the
plant the same inputs for the same messages, receive timeouts included."""

from __future__ import annotations

import numpy as np
import pytest

from firmware_sim.ecu.firmware import EcuFirmware, EcuInputs
from firmware_sim.ecu.params import TorqueRequestMode as EcuRequestMode
from firmware_sim.tcu.app import TcuApp
from firmware_sim.tcu.io import TcuState, TorqueRequestMode
from hil.analysis.report import load_trace
from hil.node.adapters.base import StepContext
from hil.node.adapters.ecu import EcuAdapter
from hil.node.adapters.tcu import TcuAdapter
from hil.node.inbox import Inbox, Rx
from hil.node.wiring import ecu_inputs, tcu_inputs_of
from hil.plant.params import ActuatorParams
from hil.plant.plant import Plant
from hil.protocol.messages import (
    DriverInput,
    EcuEngineStatus,
    PlantCrank,
    TcuDiag,
    TcuEngineTorqueReq,
)
from hil.run.closedloop import run_closed_loop
from hil.run.sim import simulate
from hil.scenario.load import load_scenario

SECONDS = 4.5
SEED = 5
#: (receiving role, message, steps whose frame of that message is lost on the way)
LOSSES = [
    ("ECU", "TCU_EngineTorqueReq", range(250, 262)),  # the request times out at the ECU
    ("TCU", "PLANT_Driveline", range(270, 300)),  # FAULT, then recovery
    ("PLANT", "TCU_ClutchCmd", range(310, 316)),  # the actuator holds, then limp home
    ("ECU", "PLANT_Crank", range(350, 380)),  # limp home, SpeedValid = 0 to the TCU
    ("TCU", "DRIVER_Input", range(390, 392)),  # two frames: no timeout
]


def _lost(role: str, name: str, step: int) -> bool:
    return any(r == role and n == name and step in steps for r, n, steps in LOSSES)


@pytest.fixture
def spy(monkeypatch):
    """Every input the ECU firmware, the TCU firmware and the plant are given, in order."""
    seen: dict[str, list] = {"ecu": [], "tcu": [], "plant": []}
    for cls, key, method in (
        (EcuFirmware, "ecu", "step"),
        (TcuApp, "tcu", "step"),
        (Plant, "plant", "advance"),
    ):
        original = getattr(cls, method)

        def wrapped(self, inputs, _original=original, _key=key):
            seen[_key].append(inputs)
            return _original(self, inputs)

        monkeypatch.setattr(cls, method, wrapped)
    return seen


def _bus_hooks(protocol):
    """The losses as `simulate` hooks: frames told apart by the DBC, steps by each node's
    HIL_Tick (the plant, which sends the ticks, goes by the ECU's: its replies follow it)."""
    ticks = {"ECU": -1, "TCU": -1}
    plant_messages = set(protocol.sent_by("PLANT"))

    def hook_for(role):
        clock = "ECU" if role == "PLANT" else role

        def hook(msg):
            name = protocol.spec_by_id(msg.arbitration_id).name
            if name == "HIL_Tick":
                ticks[role] = protocol.decode(msg.arbitration_id, msg.data).message.step_index
                return msg
            step = ticks[clock] + 1 if name in plant_messages else ticks[clock]
            return None if _lost(role, name, step) else msg

        return hook

    return {role.lower(): hook_for(role) for role in ("ECU", "TCU", "PLANT")}


def _loop_hook(role, time_s, message):
    return None if _lost(role, message.NAME, round(time_s / 0.01)) else message


def test_the_closed_loop_and_the_bus_give_the_same_inputs_with_timeouts(protocol, spy, tmp_path):
    scenario = load_scenario("launch_flat", [f"run.duration_s={SECONDS}"])
    simulate(scenario, tmp_path, seed=SEED, hooks=_bus_hooks(protocol))
    bus = {k: list(v) for k, v in spy.items()}
    for v in spy.values():
        v.clear()
    run_closed_loop(scenario, seed=SEED, message_hook=_loop_hook, quantise=True)
    loop = spy
    n = round(SECONDS / 0.01)
    assert len(bus["ecu"]) == len(loop["ecu"]) == n and len(bus["tcu"]) == len(loop["tcu"]) == n
    for key in ("ecu", "tcu", "plant"):
        for k, (a, b) in enumerate(zip(bus[key], loop[key], strict=False)):
            assert a == b, f"{key} inputs differ at step {k}:\n bus  {a}\n loop {b}"
    assert loop["plant"][: n - 1] == bus["plant"]  # the loop advances once more for the final truth

    # Not vacuous: every loss above took effect where its timeout says, and only there.
    ecu, tcu = loop["ecu"], loop["tcu"]
    assert [k for k in range(n) if not ecu[k].request_valid] == [0, *range(253, 263)]
    assert [k for k in range(n) if not ecu[k].speed_valid] == list(range(352, 380))
    assert [k for k in range(n) if not tcu[k].driveline_valid] == list(range(272, 300))
    assert all(tcu[k].driver_valid for k in range(n))
    assert [k for k in range(n) if not tcu[k].ecu_valid] == list(range(352, 380))
    # plant.advance at step k (k >= 1) is call k - 1: steps 310..312 get step 309's command
    # (stale, still valid), then the command times out and the actuator's limp home ramps it
    # down (steps 313..316), until the TCU's command is back (step 317).
    ramp = ActuatorParams().limp_home_rate_mm_s * 0.01
    cmds = [loop["plant"][k - 1].throwout_cmd_mm for k in range(310, 317)]
    assert cmds[:3] == [cmds[0]] * 3
    assert cmds[3:] == pytest.approx([cmds[0] - ramp * i for i in range(1, 5)])
    assert loop["plant"][316].throwout_cmd_mm > cmds[-1] + ramp


def test_without_quantisation_only_the_values_differ(spy):
    """The unquantised closed loop times out the same messages at the same steps."""
    scenario = load_scenario("launch_flat", [f"run.duration_s={SECONDS}"])
    run_closed_loop(scenario, seed=SEED, message_hook=_loop_hook, quantise=True)
    exact = {k: list(v) for k, v in spy.items()}
    for v in spy.values():
        v.clear()
    run_closed_loop(scenario, seed=SEED, message_hook=_loop_hook)
    flags = ("request_valid", "speed_valid")
    assert [[getattr(x, f) for f in flags] for x in spy["ecu"]] == [
        [getattr(x, f) for f in flags] for x in exact["ecu"]
    ]
    flags = ("ecu_valid", "driveline_valid", "vehicle_valid", "driver_valid")
    assert [[getattr(x, f) for f in flags] for x in spy["tcu"]] == [
        [getattr(x, f) for f in flags] for x in exact["tcu"]
    ]
    assert spy["tcu"] != exact["tcu"]  # quantisation is visible in the values


def test_the_ecu_wiring_holds_the_last_speed_and_ignores_an_invalid_request():
    crank = Rx(PlantCrank(90.0), True)
    driver = Rx(DriverInput(True, 30.0, 0.0), True)
    request = Rx(TcuEngineTorqueReq(TorqueRequestMode.OVERRIDE, 55.0), True)
    assert ecu_inputs(crank, driver, request, 83.8) == EcuInputs(
        90.0, 30.0, 55.0, EcuRequestMode.OVERRIDE, request_valid=True, speed_valid=True
    )
    lost = ecu_inputs(
        Rx(PlantCrank(90.0), False), Rx(None, False), Rx(request.message, False), 88.0
    )
    assert lost == EcuInputs(
        88.0, 0.0, 0.0, EcuRequestMode.NONE, request_valid=False, speed_valid=False
    )


def test_runtime_facts_reach_an_adapter_as_its_step_context():
    params = load_scenario("launch_flat").tcu
    adapter = TcuAdapter(params)
    inbox = Inbox(
        {
            "ECU_EngineStatus": 0.01,
            "PLANT_Driveline": 0.01,
            "PLANT_Vehicle": 0.01,
            "DRIVER_Input": 0.01,
        }
    )
    frames = adapter.step(inbox, StepContext(step_index=3, time_s=0.03, deadline_misses=65537))
    diag = next(f for f in frames if isinstance(f, TcuDiag))
    assert diag.deadline_misses == 1  # modulo 65536, as the DBC counts
    assert [f.NAME for f in frames] == [
        "TCU_EngineTorqueReq",
        "TCU_ClutchCmd",
        "TCU_ControlStatus",
        "TCU_Diag",
    ]
    assert frames[1].state is TcuState.FAULT  # nothing received: every input invalid
    every_10th = adapter.step(inbox, StepContext(step_index=10, time_s=0.1))
    assert [f.NAME for f in every_10th[4:]] == [
        "TCU_IdentStatus",
        "TCU_LearnStatus",
        "TCU_VehicleStatus",
    ]
    ecu = EcuAdapter(load_scenario("launch_flat").ecu)
    (status,) = ecu.step(Inbox({"PLANT_Crank": 0.01}), StepContext(0, 0.0))
    assert isinstance(status, EcuEngineStatus) and status.speed_valid is False


def test_one_vehicle_acceleration_the_10_ms_mean(tmp_path, protocol):
    """The plant's truth, HIL_Truth on the bus and the closed loop's metrics use one definition:
    (v(t_k) - v(t_k-1)) / 10 ms, 0 at the start."""
    trace = run_closed_loop("launch_flat", seed=2, duration_s=4.0, quantise=True)
    v = trace.true_vehicle_speed_m_s
    mean = np.concatenate([[0.0], (v[1:] - v[:-1]) / trace.dt_s])
    assert np.array_equal(trace.true_vehicle_accel_m_s2, mean)
    assert trace.true_vehicle_accel_m_s2.max() > 0.5  # the launch accelerates the car
    simulate(load_scenario("launch_flat", ["run.duration_s=4.0"]), tmp_path, seed=2)
    truth = load_trace(tmp_path / "bus.log", protocol).series["HIL_Truth"]
    # the same run on the bus (the loop sees the bus's values), HIL_Truth to 0.002 m/s^2
    assert np.abs(truth["VehicleAccel"] - mean).max() <= 0.001 + 1e-9
    assert truth["VehicleAccel"][0] == 0.0


def test_an_input_is_fresh_only_in_the_step_after_its_frame_came():
    """`Rx.fresh` (COM's update bit): a frame accepted since the last step; a valid input held
    from an older frame is not fresh, and the TCU's inputs say so."""
    inbox = Inbox({"ECU_EngineStatus": 0.01, "PLANT_Driveline": 0.01})
    status = EcuEngineStatus(False, False, True, 2.5, 83.8, 0.0, False)
    inbox.put("ECU_EngineStatus", status, 0.0)
    inbox.supervise(0.0)
    assert inbox.rx(EcuEngineStatus) == Rx(status, True, True)
    inbox.supervise(0.01)  # no frame in this step: still valid (3-cycle timeout), not fresh
    assert inbox.rx(EcuEngineStatus) == Rx(status, True, False)
    assert not tcu_inputs_of(inbox).ecu_fresh
    inbox.put("ECU_EngineStatus", status, 0.02)
    inbox.supervise(0.02)
    assert inbox.fresh("ECU_EngineStatus") and not inbox.fresh("PLANT_Driveline")
