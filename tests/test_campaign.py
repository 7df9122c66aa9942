"""`hil campaign`: matrices, cells, checks, the outputs, and a two-cell campaign on a LocalCluster."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from dataclasses import replace
from pathlib import Path

import pytest

from hil.campaign.cells import expand, fault_kind
from hil.campaign.checks import evaluate, parse_checks
from hil.campaign.errors import MatrixError
from hil.campaign.execute import finished_outcome, run_cell
from hil.campaign.matrix import load_matrix
from hil.cli import main
from hil.data import CAMPAIGNS, shipped_names

#: Every kind of the fault contract (docs/faults-contract in the notes; README "Faults").
CONTRACT_KINDS = {
    "drop", "blackout", "delay", "corrupt_crc", "freeze_counter", "stuck_signal", "sensor",
    "actuator", "spoof", "replay", "flood", "error_frames", "kill", "restart",
}  # fmt: skip

TWO_CELLS = """
description = "two short launches"
[defaults]
overrides = {"run.duration_s" = 4.5}
timeout_s = 120
checks = ["exit_status", "no_exception", "log_complete", "no_stall", "lockup",
          {engagement_time_max_s = 1.5}, {max_jerk_max_m_s3 = 10.0}]
[[groups]]
name = "nominal"
[[groups]]
name = "heavy"
sweep = {key = "vehicle.mass_kg", factors = [2.5]}
"""


def _matrix(tmp_path: Path, text: str, name: str = "m.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_the_shipped_matrices_load_and_expand():
    assert {"faults", "robustness"} <= set(shipped_names(CAMPAIGNS))
    faults = expand(load_matrix("faults"))
    assert {fault_kind(f) for c in faults for f in c.faults} >= CONTRACT_KINDS
    clocks = {fault_kind(c.faults[0]): c.clock for c in faults}
    assert clocks["kill"] == clocks["restart"] == clocks["error_frames"] == "lockstep"
    assert clocks["drop"] == clocks["blackout"] == "sim"
    robust = expand(load_matrix("robustness"))
    masses = sorted({c.overrides["vehicle.mass_kg"] for c in robust if c.group == "mass_flat"})
    assert masses == [1160.0, 1305.0, 1595.0, 1740.0, 1885.0]  # 1450 kg x 0.8 .. 1.3
    assert {c.seed for c in robust} == {1, 2, 3, 4, 5}  # 1-3; the learning groups 1-5
    assert len({c.id for c in robust}) == len(robust)


def test_cell_ids_are_stable_and_name_what_runs(tmp_path):
    path = _matrix(tmp_path, TWO_CELLS)
    a, b = expand(load_matrix(str(path))), expand(load_matrix(str(path)))
    assert [c.id for c in a] == [c.id for c in b]
    assert a[0].id.startswith("nominal-launch_flat-s1-")
    changed = _matrix(tmp_path, TWO_CELLS.replace("2.5]", "1.2]"), "n.toml")
    assert expand(load_matrix(str(changed)))[1].id != a[1].id  # another run, another folder
    argv = a[1].argv("OUT", figures=True)
    assert argv[2:5] == ["hil", "sim", "launch_flat"]
    assert "vehicle.mass_kg=3625.0" in argv and argv[-2:] == ["--out", "OUT"]
    assert a[1].argv("OUT", figures=False)[-3:] == ["--out", "OUT", "--no-figures"]


@pytest.mark.parametrize(
    ("text", "says"),
    [
        ('[[groups]]\nname = "a"\nsedes = [1]\n', "unknown keys ['sedes']"),
        ('[[groups]]\nname = "a"\nchecks = ["no_stal"]\n', "unknown check 'no_stal'"),
        ('[[groups]]\nname = "a"\nchecks = [{safe_state_within_s = "x"}]\n', "finite number"),
        ('[[groups]]\nname = "a"\noverrides = {"road.grad_pct" = 2}\n', "grad_pct"),
        ('[[groups]]\nname = "a"\nsweep = {key = "road.grade_pct"}\n', "values = [...] or factors"),
        ('[[groups]]\nname = "a"\nclock = "fast"\n', "clock: one of"),
        ('[[groups]]\nname = "a"\n[[groups]]\nname = "a"\n', "repeated: ['a']"),
        ("description = 1\n", "needs at least one [[groups]]"),
    ],
)
def test_a_bad_matrix_is_a_clear_error(tmp_path, text, says):
    path = _matrix(tmp_path, text)
    with pytest.raises(MatrixError, match=r".*") as err:
        expand(load_matrix(str(path)))
    assert says in str(err.value) and str(path) in str(err.value)


def test_a_bad_matrix_exits_2_naming_it(tmp_path, capsys):
    path = _matrix(tmp_path, '[[groups]]\nname = "a"\nseeds = [-1]\n')
    assert main(["campaign", str(path), "--out", str(tmp_path / "c")]) == 2
    assert "seeds" in capsys.readouterr().err
    assert main(["campaign", "no_such_matrix"]) == 2
    assert "not one of ['faults', 'robustness']" in capsys.readouterr().err


def _outcome(**metrics):
    return {"exit_status": 0, "timed_out": False, "wall_s": 1.0, "metrics": metrics}


def test_checks_give_the_value_and_the_limit():
    specs = parse_checks(
        ["no_stall", {"engagement_time_max_s": 1.5}, {"metric": "dissipated_energy_j", "max": 7e3}],
        "here",
    )
    good = evaluate(
        specs, _outcome(stalled=False, engagement_time_s=1.41, dissipated_energy_j=6624)
    )
    assert all(r.passed for r in good) and [r.name for r in good][0] == "timeout"
    bad = evaluate(specs, _outcome(stalled=True, engagement_time_s=2.27, dissipated_energy_j=9e3))
    assert [r.passed for r in bad] == [True, False, False, False]
    assert (bad[2].value, bad[2].limit) == (2.27, 1.5)
    none = evaluate(specs, {"exit_status": 1, "timed_out": True, "metrics": None})
    assert not any(r.passed for r in none) and none[0].reason == "timeout"


def test_reaction_checks_read_the_faults_record():
    specs = parse_checks(
        [{"safe_state_within_s": 0.1, "state": "FAULT"}, "recovered", "faults_injected"], "here"
    )
    fault = {"fault": "blackout:message=ECU_EngineStatus", "events": 10}
    ok = dict(fault, reaction={"tcu_state": "FAULT", "latency_cycles": 8, "recovered": True})
    res = evaluate(specs, _outcome(faults=[ok]))
    assert all(r.passed for r in res) and res[1].value == 0.08
    slow = dict(ok, reaction={"tcu_state": "FAULT", "latency_cycles": 30, "recovered": False})
    res = evaluate(specs, _outcome(faults=[dict(slow, events=0)]))
    assert [r.passed for r in res] == [True, False, False, False]
    res = evaluate(specs, _outcome())  # a run that does not record its faults fails them
    assert [r.reason for r in res[1:]] == ["metrics.json records no faults"] * 3
    (coded,) = parse_checks([{"safe_state_within_s": 0.1, "code": "ECU_TIMEOUT"}], "here")
    wrong = dict(ok, reaction={**ok["reaction"], "fault_code": "PLANT_TIMEOUT"})
    assert not evaluate([coded], _outcome(faults=[wrong]))[1].passed


def test_an_attack_cell_passes_when_the_rig_stops_naming_the_intruder():
    specs = parse_checks([{"exit_status": 1}, "intrusion_detected"], "here")
    stopped = {"exit_status": 1, "intrusion": "IntrusionError: TCU: a TCU_ClutchCmd ..."}
    assert all(r.passed for r in evaluate(specs, stopped))
    ran_on = evaluate(specs, {"exit_status": 0, "intrusion": None})
    assert [r.passed for r in ran_on] == [True, False, False]


OVER_ITS_LIMIT_THEN_NOMINAL = """
description = "a cell over its limit, then a nominal one"
[defaults]
checks = ["exit_status", "no_exception", "log_complete", "no_stall", "lockup"]
[[groups]]
name = "over"
overrides = {"run.duration_s" = 300.0}
timeout_s = 5
[[groups]]
name = "nominal"
overrides = {"run.duration_s" = 4.5}
timeout_s = 120
"""
"""A 5 s limit on 300 s simulated: over it on any machine (tens of seconds at hil sim's speed);
then the nominal cell of TWO_CELLS."""

#: What differs between two runs of the same cell: the step times measured on the host's clock.
TIMING = ("tcu_step_us_p50", "tcu_step_us_p99")


def _without_timing(metrics: dict) -> dict:
    nodes = {r: {k: v for k, v in n.items() if k != "step_us"} for r, n in metrics["nodes"].items()}
    return {**{k: v for k, v in metrics.items() if k not in TIMING}, "nodes": nodes}


@pytest.mark.slow
def test_a_cell_over_its_limit_kills_its_worker_and_later_cells_are_unchanged(tmp_path):
    """A scheduler of one worker process (with its nanny): the cell over its limit fails with
    the reason 'timeout' (its outcome written, then its worker killed); the next cell runs in
    the worker put in its place, with the metrics of the same cell run alone (a subprocess, as
    before the campaign ran cells in its workers). No exit status of a signalled process is
    asserted: none is load-proof."""
    from distributed import LocalCluster

    from hil.campaign.execute import run_cell
    from hil.campaign.runner import run_campaign

    matrix = load_matrix(str(_matrix(tmp_path, OVER_ITS_LIMIT_THEN_NOMINAL)))
    with LocalCluster(
        n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        result = run_campaign(matrix, tmp_path / "c", scheduler=cluster.scheduler_address)
    over, nominal = result.cells
    timeout = over["checks"][0]
    assert (timeout["name"], timeout["passed"], timeout["limit"]) == ("timeout", False, 5.0)
    assert timeout["reason"] == "timeout" and timeout["value"] >= 5.0
    assert not over["passed"] and over["decided_by"][0] == "timeout"
    cells = expand(matrix)
    killed = finished_outcome(tmp_path / "c", cells[0])
    assert killed["timed_out"] and killed["in_worker"]  # a result: not run again
    assert "over its wall-time limit of 5 s" in killed["stderr_tail"][-1]
    later = finished_outcome(tmp_path / "c", cells[1])
    assert nominal["passed"] and later["in_worker"] and later["pid"] != killed["pid"]
    alone = run_cell(cells[1], str(tmp_path / "alone"), figures=False)
    assert not alone["in_worker"]  # not in a Dask worker: a subprocess
    assert _without_timing(later["metrics"]) == _without_timing(alone["metrics"])


@pytest.mark.slow
def test_a_cell_over_its_limit_stops_even_where_sigint_is_ignored(tmp_path):
    """A worker started from a shell's background job passes SIGINT on ignored: a subprocess
    cell's run still stops at its limit (SIGTERM, which `hil` takes as Ctrl-C: exit 130, or
    the signal's default action if it came before `hil` took it), not killed after the grace."""
    import signal

    from hil.campaign.execute import run_cell

    text = OVER_ITS_LIMIT_THEN_NOMINAL.split("[[groups]]")
    (cell,) = expand(load_matrix(str(_matrix(tmp_path, "[[groups]]".join(text[:2])))))
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)  # inherited by the cell's run
    try:
        outcome = run_cell(cell, str(tmp_path / "c"), figures=False)
    finally:
        signal.signal(signal.SIGINT, previous)
    assert outcome["timed_out"] and not outcome["in_worker"]
    assert outcome["exit_status"] in (130, -signal.SIGTERM), outcome["stderr_tail"]


def test_an_in_process_cell_ends_as_hil_sim_would(tmp_path, monkeypatch):
    """Its output in its folder's files; a rig's error is one line and its exit status, any
    other exception a traceback (the campaign's no_exception check reads it) and exit 1."""
    import hil.run.sim
    from hil.campaign.execute import _exception
    from hil.campaign.inprocess import run_in_process

    (cell,) = expand(load_matrix(str(_matrix(tmp_path, TWO_CELLS))))[:1]
    unknown = replace(cell, scenario=str(tmp_path / "no_such.toml"))
    assert run_in_process(unknown, tmp_path, figures=False, on_timeout=print) == 2
    assert "hil sim: error: " in (tmp_path / "stderr.txt").read_text()

    def broken(*args, **kwargs):  # noqa: ANN002, ANN003, ANN202, ARG001
        raise ZeroDivisionError("division by zero")

    monkeypatch.setattr(hil.run.sim, "simulate", broken)
    assert run_in_process(cell, tmp_path, figures=False, on_timeout=print) == 1
    assert _exception(tmp_path) == "ZeroDivisionError: division by zero"
    assert "sim: launch_flat" in (tmp_path / "stderr.txt").read_text()


def test_an_interrupted_or_changed_cell_is_not_taken_as_finished(tmp_path):
    (cell,) = expand(load_matrix(str(_matrix(tmp_path, TWO_CELLS))))[:1]
    folder = tmp_path / "cells" / cell.id
    folder.mkdir(parents=True)
    (folder / "bus.log").write_text("")  # a run cut before its cell.json
    assert finished_outcome(tmp_path, cell) is None
    (folder / "cell.json").write_text(json.dumps({"spec": cell.spec(), "finished": True}))
    assert finished_outcome(tmp_path, cell) is not None
    other = replace(cell, seed=2)  # the result of another run in its folder: not its own
    assert finished_outcome(tmp_path, other) is None


@pytest.mark.slow
def test_a_two_cell_campaign_on_a_local_cluster(tmp_path, capsys):
    from hil.campaign.outputs import write_outputs
    from hil.campaign.runner import run_campaign

    matrix = load_matrix(str(_matrix(tmp_path, TWO_CELLS)))
    result = run_campaign(matrix, tmp_path / "c", workers=2)
    nominal, heavy = result.cells
    assert nominal["passed"] and nominal["metrics"]["engagement_time_s"] == pytest.approx(1.44)
    assert nominal["metrics"]["max_jerk_m_s3"] == pytest.approx(7.6, abs=0.05)
    # 2.5 x the mass: beyond the mass estimate's range (2 x the nominal), a lurch at lock-up
    assert not heavy["passed"]
    goals = {"engagement_time_s <= 1.5", "max_jerk_m_s3 <= 10"}
    assert heavy["decided_by"] and set(heavy["decided_by"]) <= goals, heavy["decided_by"]
    decided = next(c for c in heavy["checks"] if not c["passed"])
    assert decided["value"] > decided["limit"]
    assert (tmp_path / "c" / "cells" / heavy["id"] / "bus.log").is_file()
    assert not list((tmp_path / "c" / "cells").glob("*/*.png"))  # no cell figures by default
    assert heavy["run_dir"] and finished_outcome(tmp_path / "c", expand(matrix)[1])["in_worker"]
    paths = write_outputs(result)
    data = json.loads((tmp_path / "c" / "campaign.json").read_text())
    assert (data["cells_passed"], data["cells_failed"]) == (1, 1)
    assert data["cells"][1]["overrides"] == {"run.duration_s": 4.5, "vehicle.mass_kg": 3625.0}
    suite = ET.parse(tmp_path / "c" / "junit.xml").getroot().find("testsuite")
    assert (suite.get("tests"), suite.get("failures")) == ("2", "1")
    assert "| heavy-launch_flat-s1-" in (tmp_path / "c" / "campaign.md").read_text()
    assert {p.name for p in paths} >= {"campaign.json", "campaign.md", "junit.xml"}
    again = run_campaign(matrix, tmp_path / "c", workers=2)  # resumes: nothing left to run
    assert again.resumed == 2
    assert [c["checks"] for c in again.cells] == [c["checks"] for c in result.cells]


def test_the_outcome_names_a_traceback_and_an_intruder_from_the_run_folder(tmp_path):
    from hil.campaign.execute import _exception, _intrusion

    (tmp_path / "nodes").mkdir()
    (tmp_path / "stderr.txt").write_text("sim: launch_flat\n  t =   1.00 s\n")
    assert _exception(tmp_path) is None and _intrusion(tmp_path) is None
    (tmp_path / "nodes" / "tcu.txt").write_text(
        'TCU: started\nTraceback (most recent call last):\n  File "x.py", line 1, in <module>\n'
        "    f()\nZeroDivisionError: division by zero\nTCU: stopped\n"
    )
    assert _exception(tmp_path) == "tcu: ZeroDivisionError: division by zero"
    (tmp_path / "stderr.txt").write_text(
        "hil sim: error: the run stopped: TCU: a TCU_ClutchCmd (0x100) this node did not send\n"
    )
    assert _intrusion(tmp_path).startswith("hil sim: error: the run stopped: TCU")


def test_an_attack_passes_only_when_every_injected_frame_was_judged_forged():
    specs = parse_checks(["attack_rejected"], "here")
    spoof = {"fault": "spoof:message=TCU_ClutchCmd,rate_hz=1000", "kind": "spoof", "events": 500}
    auth = {"verified": True, "verdicts": {"authentic": 7002, "failed MAC": 500}}
    (_, ok) = evaluate(specs, _outcome(faults=[spoof], authentication=auth))
    assert ok.passed and (ok.value, ok.limit) == (500, 500)
    leaked = {"verified": True, "verdicts": {"authentic": 7003, "failed MAC": 499}}
    (_, bad) = evaluate(specs, _outcome(faults=[spoof], authentication=leaked))
    assert not bad.passed and (bad.value, bad.limit) == (499, 500)
    (_, off) = evaluate(specs, _outcome(faults=[spoof], authentication={"verified": False}))
    assert not off.passed and "not verified" in off.reason


def test_a_group_s_bus_is_given_to_its_cells_runs(tmp_path, udp_spec):
    """``bus = {...}``: each cell runs on that bus (a process run: clock auto is lockstep), not
    on one of its own; a sim cell has none to take."""
    port = udp_spec.kwargs()["port"]
    text = f"""
[[groups]]
name = "on_the_bench_bus"
overrides = {{ "run.duration_s" = 0.3 }}
checks = ["exit_status"]
bus = {{ interface = "udp_multicast", kwargs = {{ port = {port} }} }}
"""
    (cell,) = expand(load_matrix(str(_matrix(tmp_path, text))))
    assert cell.clock == "lockstep"
    argv = cell.argv("OUT", figures=False)
    assert argv[argv.index("--interface") + 1] == "udp_multicast"
    assert argv[argv.index("--bus-kwargs") + 1] == f"port={port}"
    outcome = run_cell(cell, str(tmp_path / "c"), figures=False)
    assert outcome["exit_status"] == 0, outcome["stderr_tail"]
    record = json.loads((Path(outcome["run_dir"]) / "provenance.json").read_text())
    assert record["run"]["bus"]["options"]["port"] == port
    for bad, says in (
        ('{ channel = "vcan0" }', "interface is required"),
        ('{ interface = "socketcan", speed = 1 }', "unknown key 'speed'"),
        ('{ interface = "udp_multicast", kwargs = { port = [1] } }', "kwargs.port"),
    ):
        with pytest.raises(MatrixError, match=says):
            load_matrix(
                str(_matrix(tmp_path, text.replace(text[text.index("bus = ") + 6 :].strip(), bad)))
            )
    with pytest.raises(MatrixError, match="in-process bus"):
        load_matrix(str(_matrix(tmp_path, text + 'clock = "sim"\n')))
