"""The closed-loop launch of Figs. 5, 6: `hil.run.sim.simulate` on the configured scenario
(`launch_flat`), then `hil.analysis.report.write_report` (metrics.json, torques.png, speeds.png from the
bus log), copied as fig5_torques.png and fig6_speeds.png, and the quantities of Figs. 5-6
measured on the decoded bus log (`launch_rows.measure_launch`). Skipped, with the reason, when
the TCU firmware (`firmware_sim/tcu/app.py`) is not there or when asked to."""

from __future__ import annotations

import importlib.util
import shutil
from pathlib import Path

from hil.paper.config import ReproduceConfig
from hil.paper.launch_rows import measure_launch
from hil.paper.records import ClosedLoopResult

__all__ = ["SIGNALS_FIG5", "SIGNALS_FIG6", "TCU_APP_MODULE", "run_launch_figs_5_6"]

TCU_APP_MODULE = "firmware_sim.tcu.app"

SIGNALS_FIG5 = (
    ("TCU_ControlStatus", "ClutchTorqueSetpoint"),
    ("TCU_ControlStatus", "ClutchTorqueEstimate"),
    ("ECU_EngineStatus", "EngineTorqueActual"),
)
SIGNALS_FIG6 = (
    ("ECU_EngineStatus", "EngineSpeed"),
    ("PLANT_Driveline", "ClutchSpeed"),
    ("TCU_ControlStatus", "ClutchSpeedRef"),
)


def run_launch_figs_5_6(out_dir: Path, config: ReproduceConfig) -> ClosedLoopResult:
    """The closed-loop launch of Figs. 5, 6 into out_dir/closed_loop (or why it was not run)."""
    if config.skip_closed_loop:
        return ClosedLoopResult(
            "skipped", "skipped on request (--skip-closed-loop)", config.scenario
        )
    if importlib.util.find_spec(TCU_APP_MODULE) is None:
        return ClosedLoopResult(
            "skipped",
            f"the TCU firmware ({TCU_APP_MODULE.replace('.', '/')}.py) is not present yet",
            config.scenario,
        )
    from hil.analysis.report import load_trace, write_report
    from hil.protocol import Protocol
    from hil.run.sim import simulate
    from hil.scenario.load import load_scenario

    run_dir = out_dir / "closed_loop"
    run_dir.mkdir(parents=True, exist_ok=True)
    try:
        scenario = load_scenario(config.scenario)
        sim = simulate(scenario, run_dir, seed=config.seed)
        metrics = write_report(run_dir)
        trace = load_trace(run_dir / "bus.log", Protocol())
        quantities = measure_launch(
            trace, scenario.clutch.close_point_mm, scenario.noise.clutch_speed_std_rad_s
        )
    except Exception as exc:  # noqa: BLE001 - reported in the table and by the CLI's exit status
        return ClosedLoopResult(
            "failed", f"{type(exc).__name__}: {exc}", config.scenario, run_dir=str(run_dir)
        )
    copied = []
    for src, dst in (("torques.png", "fig5_torques.png"), ("speeds.png", "fig6_speeds.png")):
        if (run_dir / src).is_file():
            shutil.copyfile(run_dir / src, out_dir / dst)
            copied.append(dst)
    samples = {f"{m}.{s}": int(len(trace.get(m, s)[1])) for m, s in (*SIGNALS_FIG5, *SIGNALS_FIG6)}
    _, kiss_est = trace.get("TCU_IdentStatus", "KissPointEstimate")
    return ClosedLoopResult(
        "ok",
        f"{scenario.name}: {sim.steps} steps, seed {config.seed}",
        config.scenario,
        run_dir=str(run_dir),
        metrics=metrics,
        figures=tuple(copied),
        signal_samples=samples,
        steps=sim.steps,
        wall_s=sim.wall_s,
        kisspoint_initial_mm=float(kiss_est[0]) if len(kiss_est) else None,
        quantities=quantities,
    )
