"""The run's figures read at a glance (`hil.analysis.figures`) and campaign.png's distributions
(`hil.campaign.figure`): what each figure shows, checked on its spec."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hil.analysis.figures import figure_specs
from hil.analysis.report import load_trace, write_report
from hil.campaign.figure import launch_cells
from hil.faults.spec import parse_fault
from hil.protocol import Protocol
from hil.run.sim import simulate
from hil.scenario.load import load_scenario


@pytest.fixture(scope="module")
def launched(tmp_path_factory):
    """A launch with a fault window, reported with its figures: its folder and metrics."""
    folder = tmp_path_factory.mktemp("figures")
    fault = parse_fault("drop:target=tcu,rate=0.05,start_s=2.4,duration_s=0.3")
    simulate(load_scenario("launch_flat", ["run.duration_s=4.0"]), folder, seed=1, faults=[fault])
    return folder, write_report(folder)


def test_a_launch_s_figures_show_the_launch_its_marks_and_the_run(launched) -> None:
    tmp_path, metrics = launched
    specs = {
        s.path.name: s
        for s in figure_specs(
            load_trace(tmp_path / "bus.log", Protocol.shared()), tmp_path, metrics
        )
    }
    assert set(specs) == {"torques.png", "speeds.png", "throwout.png", "estimate.png"}
    torques = specs["torques.png"]
    lines = {line.label: line for line in torques.panels[0][1]}
    setpoint = lines["T_fc set-point"]
    assert np.nanmax(setpoint.y) > 200  # on its way to its hold (420 Nm) after lock-up
    lo, hi = torques.ylims[0]
    assert hi < 200 and hi > np.nanmax(lines["T_e engine"].y)  # the launch fills the panel
    # the truth a band under the estimate: both visible
    assert lines["T_fc true"].width > 3 * lines["T_fc estimate (16b)"].width
    launch = metrics["launches"][0]
    marks = {m.label: m.t for m in torques.markers}
    assert marks["launch request"] == 2.0
    assert (
        abs(marks["lock-up"] - launch["lockup_time_s"]) <= 0.02
    )  # the TCU's ENGAGED, the truth's lock
    assert [(s.t0, round(s.t1, 9), s.label) for s in torques.spans] == [(2.4, 2.7, "fault: drop")]
    assert "launch_flat, seed 1" in torques.subtitle and "lockstep clock" in torques.subtitle
    # the speed references only while the TCU launches: nothing drawn from 0 at the start
    ref = next(x for x in specs["speeds.png"].panels[0][1] if x.label == "w_engine reference")
    assert (
        np.isnan(ref.y[ref.t < 1.9]).all()
        and np.isfinite(ref.y[(ref.t > 2.1) & (ref.t < 3.0)]).all()
    )
    assert specs["speeds.png"].ylims == (None,)  # the whole run: nothing held to clip


def test_campaign_distributions_count_only_cells_held_to_the_launch_goals() -> None:
    def cell(*names: str) -> dict:
        return {"checks": [{"name": n} for n in names], "passed": True, "metrics": {}}

    launch = cell("exit_status", "engagement_time_s <= 1.5", "max_jerk_m_s3 <= 10")
    safe = cell("exit_status", "safe_state_within_s=0.1", "recovered")
    assert launch_cells([launch, safe]) == [launch]


def test_the_figures_are_drawn_with_the_marks(launched) -> None:
    tmp_path, metrics = launched
    assert set(metrics["figures"]) == {"torques.png", "speeds.png", "throwout.png", "estimate.png"}
    assert all((tmp_path / name).stat().st_size > 10_000 for name in metrics["figures"])
    assert json.loads((tmp_path / "metrics.json").read_text())["figures"] == metrics["figures"]
