"""Faults as data (`hil.faults`): the grammar of ``--fault`` and ``[[faults]]``, its errors, the
canonical text, seeds, and the command line."""

from __future__ import annotations

import subprocess
import sys

import pytest

from hil.faults import FaultError, FaultSpec, fault_from_table, parse_fault
from hil.faults.attack import frames_in_step
from hil.faults.plan import FaultPlan
from hil.scenario.load import ScenarioError, load_scenario

GOOD = [
    "drop:target=tcu,rate=0.2",
    "drop:message=PLANT_Driveline,rate=0.5,seed=7",
    "blackout:message=ECU_EngineStatus,start_s=1.0,duration_s=1.0",
    "delay:target=tcu,message=PLANT_Driveline,delay_s=0.03",
    "corrupt_crc:message=PLANT_Driveline,rate=0.5",
    "freeze_counter:message=ECU_EngineStatus,start_s=1.0,duration_s=0.3",
    "stuck_signal:signal=PLANT_Driveline.ThrowoutPosMeas,value=2.0",
    "sensor:sensor=crank_speed,mode=lost,start_s=1.0,duration_s=0.3",
    "sensor:sensor=throwout_position,mode=offset,value=0.5",
    "actuator:mode=slow,value=5.0",
    "actuator:mode=stuck,value=0.0,start_s=1.0",
    'spoof:message=TCU_ClutchCmd,rate_hz=1000.0,signals="TcuState=1;ThrowoutPosCmd=0"',
    "flood:id=0x050,rate_hz=2000.0",
    "error_frames:rate_hz=500.0",
    "kill:node=ecu,start_s=1.2",
    "restart:node=tcu,start_s=1.0,duration_s=0.5",
    "kiss_shift:delta_mm=-0.7,start_s=1.0",
    "kiss_shift:delta_mm=0.35,start_s=0.5,duration_s=2.0",
]


@pytest.mark.parametrize("text", GOOD)
def test_the_canonical_text_parses_back_to_the_same_fault(text: str) -> None:
    spec = parse_fault(text)
    assert isinstance(spec, FaultSpec)
    assert parse_fault(spec.text) == spec
    assert str(spec) == spec.text
    with pytest.raises(AttributeError):
        spec.rate = 1.0  # type: ignore[misc]  (frozen)


def test_canonical_text_orders_the_keys_and_spells_numbers_one_way() -> None:
    assert parse_fault("drop:rate=.2,target=tcu").text == "drop:target=tcu,rate=0.2"
    assert parse_fault("blackout:duration_s=1,message=ECU_EngineStatus,start_s=1").text == (
        "blackout:message=ECU_EngineStatus,start_s=1.0,duration_s=1.0"
    )
    assert parse_fault("flood:id=80").text == "flood:id=0x050"


@pytest.mark.parametrize(
    ("text", "says"),
    [
        ("drop:rate=0.1", "give target=ecu|tcu|plant and/or message=NAME"),
        ("dorp:rate=0.1", "unknown fault kind 'dorp'"),
        ("drop:target=tcu,rate=0.2,rat=1", "unknown key 'rat'"),
        ("drop:target=tcu", "missing key(s) rate"),
        ("drop:target=tcu,rate=1.5", "rate=1.5 must be in [0, 1]"),
        ("drop:target=tcu,rate=lots", "rate='lots': expected a number"),
        ("drop:target=tcu,rate=nan", "expected a finite number"),
        ("drop:target=gearbox,rate=0.1", "target='gearbox' must be one of ecu, tcu, plant"),
        ("drop:target=ecu,message=PLANT_Driveline,rate=0.1", "does not reach target=ecu"),
        ("blackout:message=NoSuch", "message='NoSuch' is not in the DBC"),
        ("blackout:message=HIL_Tick", "the rig's clock"),
        ("blackout:message=HIL_TickAuth", "the rig's clock"),
        ("drop:target=tcu,message=PLANT_DrivelineAuth,rate=0.1", "crypto PDU of PLANT_Driveline"),
        ("blackout:message=ECU_EngineStatus,duration_s=0", "duration_s=0 must be in (0,"),
        ("blackout:message=ECU_EngineStatus,start_s=-1", "start_s=-1 must be in [0,"),
        ("corrupt_crc:message=TCU_Diag", "TCU_Diag has no E2E protection"),
        ("stuck_signal:signal=PLANT_Driveline,value=1", "must be MESSAGE.Signal"),
        ("stuck_signal:signal=PLANT_Driveline.Nope,value=1", "has no signal 'Nope'"),
        ("sensor:sensor=oil_pressure,mode=stuck", "sensor='oil_pressure' must be one of"),
        ("sensor:sensor=wheel_speed,mode=lost", "use blackout:message=PLANT_Driveline"),
        ("sensor:sensor=wheel_speed,mode=offset", "mode=offset needs value=X"),
        ("actuator:mode=wobbly", "mode='wobbly' must be one of stuck, slow"),
        ("actuator:mode=slow,value=0.5", "value=0.5 must be in [1, 1000]"),
        ("spoof:message=TCU_ClutchCmd,signals=TcuState", "is not Signal=value"),
        ("replay:log=/no/such.log,message=TCU_ClutchCmd", "no such file"),
        ("flood:id=0x800", "id=2048 must be in [0, 2047]"),
        ("kill:node=plant", "the plant is the rig's master"),
        ("restart:node=tcu,start_s=1", "missing key(s) duration_s"),
        ("drop:target=tcu,rate=0.1,rate=0.2", "key 'rate' given twice"),
        ("drop:target", "'target' is not key=value"),
        ("kiss_shift:start_s=1.0", "missing key(s) delta_mm"),
        ("kiss_shift:delta_mm=inf", "delta_mm='inf': expected a finite number"),
        ("kiss_shift:delta_mm=thin", "delta_mm='thin': expected a number"),
        ("kiss_shift:delta_mm=60", "kiss_shift: delta_mm=60 must be in [-50, 50]"),
        ("kiss_shift:delta_mm=0.5,value=1", "unknown key 'value'"),
    ],
)
def test_a_bad_fault_is_refused_naming_the_key(text: str, says: str) -> None:
    with pytest.raises(FaultError) as info:
        parse_fault(text)
    assert says in str(info.value), str(info.value)
    assert repr(text) in str(info.value)  # the option as given


def test_a_toml_table_is_the_same_fault_as_the_cli_form() -> None:
    table = {"kind": "drop", "target": "tcu", "rate": 0.2}
    assert fault_from_table(table, "x.toml") == parse_fault("drop:target=tcu,rate=0.2")
    with pytest.raises(FaultError, match=r"x.toml \[\[faults\]\] #2: drop: rate=2"):
        fault_from_table({"kind": "drop", "target": "tcu", "rate": 2}, "x.toml [[faults]] #2")


def test_a_scenario_file_carries_its_faults(tmp_path) -> None:
    path = tmp_path / "faulty.toml"
    path.write_text(
        '[run]\nduration_s = 2.5\n\n[[faults]]\nkind = "drop"\ntarget = "tcu"\nrate = 0.2\n\n'
        '[[faults]]\nkind = "kill"\nnode = "ecu"\nstart_s = 1.5\n'
    )
    scenario = load_scenario(path)
    assert [f.text for f in scenario.faults] == [
        "drop:target=tcu,rate=0.2",
        "kill:node=ecu,start_s=1.5",
    ]
    assert scenario.as_dict()["faults"] == [f.text for f in scenario.faults]
    path.write_text('[[faults]]\nkind = "kill"\nnode = "plant"\n')
    with pytest.raises(ScenarioError, match=r"faulty.toml: \[\[faults\]\] #1: kill: node='plant'"):
        load_scenario(path)
    path.write_text('faults = "drop"\n')
    with pytest.raises(ScenarioError, match="array of tables"):
        load_scenario(path)


def test_seeds_are_given_or_derived_from_the_run_seed_and_the_fault() -> None:
    a, b = parse_fault("drop:target=tcu,rate=0.2"), parse_fault("drop:target=ecu,rate=0.2")
    assert a.seed_for(1) == a.seed_for(1) != a.seed_for(2)
    assert a.seed_for(1) != b.seed_for(1)
    assert parse_fault("drop:target=tcu,rate=0.2,seed=9").seed_for(1) == 9


def test_rates_are_in_simulated_steps_without_drift() -> None:
    assert [frames_in_step(1000.0, k) for k in range(3)] == [10, 10, 10]
    assert sum(frames_in_step(30.0, k) for k in range(100)) == 30  # 0.3 per step
    assert sum(frames_in_step(250.0, k) for k in range(100)) == 250


def test_what_the_nodes_need_not_wait_for() -> None:
    plan = FaultPlan(
        [parse_fault("blackout:message=ECU_EngineStatus,start_s=1.0,duration_s=0.5"),
         parse_fault("restart:node=tcu,start_s=2.0,duration_s=0.5")],
        1,
    )  # fmt: skip
    # a blacked-out collection message takes its SecOC crypto PDU with it (the recorder
    # waits for both in lockstep)
    blacked_out = {"ECU_EngineStatus", "ECU_EngineStatusAuth"}
    assert plan.absent("tcu", 99) == frozenset()
    assert plan.absent("tcu", 100) == blacked_out
    assert plan.absent("tcu", 149) == blacked_out and not plan.absent("tcu", 150)
    assert "TCU_ClutchCmd" in plan.absent("plant", 200) and not plan.absent("plant", 250)
    assert plan.down("tcu") == (200, 250) and plan.down("ecu") is None


def _hil(*args: str) -> subprocess.CompletedProcess[str]:
    cmd = [sys.executable, "-m", "hil", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=60, check=False)


@pytest.mark.parametrize("command", ["sim", "run", "node tcu"])
def test_a_bad_fault_on_the_command_line_is_exit_2_without_a_traceback(command: str) -> None:
    done = _hil(*command.split(), "--fault", "drop:target=tcu,rate=7")
    assert done.returncode == 2, done.stderr
    assert "--fault 'drop:target=tcu,rate=7': drop: rate=7 must be in [0, 1]" in done.stderr
    assert "Traceback" not in done.stderr


def test_the_gateway_refuses_faults_that_have_no_place_on_a_wire() -> None:
    from hil.faults.gateway import check_gateway_faults

    check_gateway_faults([parse_fault("drop:target=tcu,rate=0.2")])
    with pytest.raises(FaultError, match="a kill fault has no place on a wire"):
        check_gateway_faults([parse_fault("kill:node=ecu")])
