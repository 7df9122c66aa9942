"""One time base: every step period is firmware_sim.timebase.STEP_S. A scenario (a file or an
override) or a DBC that makes the time bases disagree is refused with exit 2, naming the keys;
the firmware's and the plant's defaults are the one definition."""

from __future__ import annotations

import dataclasses

import pytest

from firmware_sim.ecu import EcuParams
from firmware_sim.tcu.mpc_params import MpcParams
from firmware_sim.tcu.params import TcuParams
from firmware_sim.timebase import STEP_S
from hil.cli import main
from hil.data import data_path
from hil.errors import UsageError
from hil.plant.params import PlantParams
from hil.protocol import DbcError, Protocol
from hil.protocol.protocol import require_rig_tick
from hil.scenario.load import Scenario, ScenarioError, load_scenario


def test_every_step_period_defaults_to_the_one_time_base():
    assert STEP_S == 0.01
    assert TcuParams().dt_s == MpcParams().dt_s == EcuParams().dt_s == STEP_S
    assert PlantParams().frame_s == STEP_S
    assert Protocol().spec("HIL_Tick").cycle_time_s == pytest.approx(STEP_S)


@pytest.mark.parametrize(
    ("overrides", "named"),
    [
        (["tcu.dt_s=0.02"], ["tcu.dt_s=0.02"]),
        (["tcu.mpc.dt_s=0.005"], ["tcu.mpc.dt_s=0.005"]),
        (["ecu.dt_s=0.05"], ["ecu.dt_s=0.05"]),
        (
            ["tcu.dt_s=0.02", "tcu.mpc.dt_s=0.02", "ecu.dt_s=0.05"],
            ["tcu.dt_s=0.02", "tcu.mpc.dt_s=0.02", "ecu.dt_s=0.05"],
        ),
    ],
)
def test_another_step_is_refused_naming_every_key(overrides, named, capsys, tmp_path):
    with pytest.raises(ScenarioError) as err:
        load_scenario("launch_flat", overrides)
    for key in named:
        assert key in str(err.value)
    assert isinstance(err.value, UsageError) and isinstance(err.value, ValueError)
    args = ["sim", "launch_flat", "--out", str(tmp_path / "run")]
    for item in overrides:
        args += ["--set", item]
    assert main(args) == 2
    message = capsys.readouterr().err
    assert all(key in message for key in named) and "0.01" in message
    assert not (tmp_path / "run" / "bus.log").exists()  # nothing ran


def test_the_rig_step_itself_is_accepted():
    s = load_scenario("launch_flat", ["tcu.dt_s=0.01", "tcu.mpc.dt_s=0.01", "ecu.dt_s=0.01"])
    assert s.tcu.dt_s == s.tcu.mpc.dt_s == s.ecu.dt_s == STEP_S


def test_a_scenario_file_with_another_step_is_refused(tmp_path):
    path = tmp_path / "slow.toml"
    path.write_text('description = "an ECU task at 20 ms"\n[ecu]\ndt_s = 0.02\n')
    with pytest.raises(ScenarioError, match=r"slow\.toml.*ecu\.dt_s=0\.02"):
        load_scenario(str(path))


def test_a_scenario_built_in_code_with_another_step_is_refused():
    s = load_scenario("launch_flat")
    slow = dataclasses.replace(s.tcu, dt_s=0.02, mpc=dataclasses.replace(s.tcu.mpc, dt_s=0.02))
    with pytest.raises(ValueError, match=r"tcu\.dt_s=0\.02, tcu\.mpc\.dt_s=0\.02"):
        dataclasses.replace(s, tcu=slow)
    assert isinstance(s, Scenario)


def test_a_dbc_whose_tick_cycles_at_another_period_is_refused(tmp_path, monkeypatch, capsys):
    text = data_path("dbc", "clutch_hil.dbc").read_text()
    tick_id = Protocol().spec("HIL_Tick").frame_id
    line = f'BA_ "GenMsgCycleTime" BO_ {tick_id} 10;'
    assert line in text
    other = tmp_path / "slow_tick.dbc"
    other.write_text(text.replace(line, f'BA_ "GenMsgCycleTime" BO_ {tick_id} 20;'))
    with pytest.raises(DbcError, match="HIL_Tick has GenMsgCycleTime 20 ms"):
        require_rig_tick(Protocol(other))  # what every node and the CAN-free loop check
    monkeypatch.setenv("CLUTCH_HIL_DBC", str(other))
    assert main(["sim", "launch_flat", "--out", str(tmp_path / "run")]) == 2
    assert "HIL_Tick" in capsys.readouterr().err
    # a log is decoded with any DBC: the check is the rig's, not the decoder's
    log = tmp_path / "one.log"
    log.write_text("(0.000000) can0 080#0000000000000000 R\n")
    assert main(["decode", str(log), "--dbc", str(other)]) in (0, 1)
