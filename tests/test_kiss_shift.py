"""The plant fault ``kiss_shift:delta_mm=...,start_s=...``: the true kiss point of the current
and every later engagement moves (a clutch's wear, a thermal shift), the truth shows it, it is
recorded like every fault, and a shift that leaves the clutch's working range is refused."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hil.analysis.report import load_trace, write_report
from hil.cli import main
from hil.faults import FaultError, parse_fault
from hil.faults.plant import check_plant_faults
from hil.plant.actuator import KissPointTracker
from hil.plant.params import ClutchParams
from hil.run.sim import simulate
from hil.scenario.load import load_scenario

SHORT = ["run.duration_s=1.0"]


def _kiss(run_dir) -> tuple[np.ndarray, np.ndarray]:
    truth = load_trace(run_dir / "bus.log", _protocol()).series["HIL_Truth"]
    return truth["t_s"], truth["TrueKissPoint"]


def _protocol():
    from hil.protocol import Protocol

    return Protocol()


def test_the_true_kiss_point_follows_the_shift_from_its_start(tmp_path) -> None:
    fault = parse_fault("kiss_shift:delta_mm=-0.5,start_s=0.5")
    assert fault.where == "plant.clutch" and fault.delta_mm == -0.5
    simulate(load_scenario("launch_flat", SHORT), tmp_path, seed=1, faults=[fault])
    t, kiss = _kiss(tmp_path)
    assert np.all(kiss[t < 0.5 - 1e-9] == pytest.approx(4.2))
    assert np.all(kiss[t >= 0.5 - 1e-9] == pytest.approx(3.7))
    events = [json.loads(x) for x in (tmp_path / "faults.jsonl").read_text().splitlines()]
    assert events == [
        {
            "t_s": 0.5,
            "step": 50,
            "kind": "kiss_shift",
            "target": "plant.clutch",
            "fault": "kiss_shift:delta_mm=-0.5,start_s=0.5",
            "node": "plant",
            "frame": None,
            "delta_mm": -0.5,
            "kiss_point_mm": 3.7,
        }
    ]
    (record,) = write_report(tmp_path)["faults"]
    assert (record["kind"], record["target"], record["events"]) == ("kiss_shift", "plant.clutch", 1)


def test_a_shift_with_a_window_ends_with_it(tmp_path) -> None:
    fault = parse_fault("kiss_shift:delta_mm=0.3,start_s=0.2,duration_s=0.3")
    simulate(load_scenario("launch_flat", SHORT), tmp_path, seed=1, faults=[fault])
    t, kiss = _kiss(tmp_path)
    inside = (t >= 0.2 - 1e-9) & (t < 0.5 - 1e-9)
    assert np.all(kiss[inside] == pytest.approx(4.5))
    assert np.all(kiss[~inside] == pytest.approx(4.2))
    events = [json.loads(x) for x in (tmp_path / "faults.jsonl").read_text().splitlines()]
    assert [(e["step"], e["delta_mm"], e["kiss_point_mm"]) for e in events] == [
        (20, 0.3, 4.5),
        (50, 0.0, 4.2),
    ]


def test_the_shift_holds_for_every_later_engagement_on_top_of_the_drift() -> None:
    tracker = KissPointTracker(ClutchParams(kiss_point_drift_mm=0.1))
    tracker.shift(-0.4)
    assert tracker.kiss_point_mm == pytest.approx(3.8)  # at once, mid-engagement
    for engagement in (1, 2):
        tracker.update(5.0)  # touches
        tracker.update(0.5)  # fully open: the next engagement
        assert tracker.engagement == engagement
        assert tracker.kiss_point_mm == pytest.approx(4.2 + 0.1 * engagement - 0.4)
    tracker.shift(0.0)
    assert tracker.kiss_point_mm == pytest.approx(4.4)
    with pytest.raises(ValueError, match="kiss_shift: delta_mm=3 moves the kiss point"):
        tracker.shift(3.0)


@pytest.mark.parametrize(
    ("faults", "says"),
    [
        (["kiss_shift:delta_mm=2.9"], "delta_mm=2.9 moves the true kiss point 4.2 mm to 7.1 mm"),
        (["kiss_shift:delta_mm=-3.2,start_s=1"], "to 1 mm, outside (clutch.open_threshold_mm=1"),
        (
            ["kiss_shift:delta_mm=1.5", "kiss_shift:delta_mm=1.5,start_s=2.0"],
            "delta_mm=1.5 (with the other shifts active then: 3)",
        ),
    ],
)
def test_a_shift_outside_the_clutch_is_refused_naming_the_fault(faults, says) -> None:
    specs = [parse_fault(f) for f in faults]
    with pytest.raises(FaultError) as info:
        check_plant_faults(specs, load_scenario("launch_flat").plant_params())
    assert says in str(info.value) and "kiss_shift" in str(info.value), str(info.value)
    # shifts that do not overlap do not add up
    apart = ["kiss_shift:delta_mm=1.5,duration_s=1.0", "kiss_shift:delta_mm=1.5,start_s=2.0"]
    check_plant_faults([parse_fault(f) for f in apart], load_scenario("launch_flat").plant_params())


def test_hil_sim_refuses_a_bad_shift_with_exit_2(tmp_path, capsys) -> None:
    out = str(tmp_path / "run")
    assert main(["sim", "launch_flat", "--fault", "kiss_shift:delta_mm=3.0", "--out", out]) == 2
    err = capsys.readouterr().err
    assert "hil sim: error: --fault 'kiss_shift:delta_mm=3.0': kiss_shift: delta_mm=3" in err
    assert "clutch.close_point_mm=7" in err and "Traceback" not in err
    with pytest.raises(SystemExit) as usage:  # argparse's usage error
        main(["sim", "launch_flat", "--fault", "kiss_shift:delta_mm=nan", "--out", out])
    assert usage.value.code == 2
    assert "delta_mm='nan': expected a finite number" in capsys.readouterr().err
    # against the scenario's clutch, overrides included: a kiss point of 5.5 mm leaves room
    # for +1.2 mm only up to a closing point above 6.7 mm
    assert (
        main(["sim", "launch_flat", "--set", "clutch.kiss_point_mm=5.5", "--set",
              "clutch.close_point_mm=6.5", "--fault", "kiss_shift:delta_mm=1.2", "--out", out])
        == 2
    )  # fmt: skip
    assert "5.5 mm to 6.7 mm" in capsys.readouterr().err


def test_a_scenario_file_s_bad_shift_is_refused_too(tmp_path, capsys) -> None:
    path = tmp_path / "worn.toml"
    path.write_text('[[faults]]\nkind = "kiss_shift"\ndelta_mm = -3.5\nstart_s = 1.0\n')
    assert main(["sim", str(path), "--out", str(tmp_path / "run")]) == 2
    assert "kiss_shift: delta_mm=-3.5 moves the true kiss point" in capsys.readouterr().err


def test_hil_run_refuses_a_bad_shift_before_any_node_starts(udp_spec, tmp_path, capsys) -> None:
    out = tmp_path / "run"
    args = ["run", "launch_flat", "--clock", "lockstep", "--out", str(out)]
    assert main([*args, *udp_spec.to_cli_args(), "--fault", "kiss_shift:delta_mm=3.0"]) == 2
    assert "kiss_shift: delta_mm=3" in capsys.readouterr().err
    assert not (out / "nodes").exists()  # no node was started


def test_the_help_lists_every_fault_kind(capsys) -> None:
    from hil.cli.common import FAULT_KINDS
    from hil.faults.checks import KINDS

    listed = [k.split(" (")[0] for k in FAULT_KINDS.split(", ")]
    assert listed == list(KINDS)
    with pytest.raises(SystemExit):
        main(["sim", "--help"])
    assert "kiss_shift" in capsys.readouterr().out
