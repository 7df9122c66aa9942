"""`hil bench`: timing and accuracy of the TCU's parts, side by side on the same closed-loop data.

One closed-loop run (plant, ECU and TCU in the rig's lockstep order, `hil.run.closedloop`) gives
the data: the TCU's inputs of every step, the MPC problem of every step in which the MPC ran,
and the identification windows of every launch. On that data:

- ``tcu_step``: a fresh `TcuApp` replays the recorded inputs (the same trajectory, since the
  firmware is deterministic); its step wall time;
- ``mpc_osqp`` / ``mpc_exact`` / ``mpc_cvxpy``: the firmware's OSQP controller, daqp (exact,
  dense active set) and a parametrised cvxpy problem on exactly the same QPs, and the largest
  first-move difference OSQP vs exact;
- ``ident_tr`` / ``ident_lm``: the trust region and Levenberg-Marquardt on every sliding window
  of slip-phase samples (measured throwout position, measured slip, the TCU's torque estimate),
  each started from both bounds (the worst case), against the plant's true kiss-point.

``launch_quality`` (`hil.paper.launch_quality`): launch_flat and launch_uphill over seeds 1-10
with `hil sim`, from their bus logs: engagement time, max jerk, min engine speed, the lurch
measure, the clutch-torque estimate's RMS, max and lag, the largest request step, each row
against the goals.

Besides, the rig's speed (`hil.paper.bench_speed`): ``sim_realtime_factor`` and
``lockstep_realtime_factor`` (medians of `BenchConfig.speed_runs` runs of launch_flat),
``codec_us_per_frame`` (one frame through `Sender.message` and `Receiver.accept`),
``secoc_us_per_frame`` (what SecOC adds per authenticated frame: freshness, MAC, verify) and
``cli_help_s`` (the start-up of ``hil --help``); its memory (`hil.paper.bench_memory`):
``peak_rss_mb_1h`` (an hour of repeated_launches in ``hil sim``) and ``peak_rss_mb_flood`` (7 s
under a 100 kHz flood).

Times are medians and 99th percentiles in microseconds: ratios between rows are meaningful,
absolute values depend on the machine (recorded in the output).
"""

from __future__ import annotations

import json
import os
import platform
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from firmware_sim.tcu.app import TcuApp
from firmware_sim.tcu.io import TcuInputs, TcuState
from firmware_sim.tcu.kisspoint import IdentStatus, trust_region_kisspoint
from firmware_sim.tcu.params import TcuParams
from hil.paper.bench_memory import memory_runs
from hil.paper.bench_mpc import (
    MpcStepData,
    build_qps,
    summarize_us,
    time_cvxpy,
    time_exact,
    time_osqp,
)
from hil.paper.bench_speed import (
    SPEED_RUNS,
    bench_runs,
    cli_help_s,
    codec_us_per_frame,
    logged_frames,
    secoc_us_per_frame,
    sim_bus_log,
)
from hil.paper.kisspoint_lm import lm_kisspoint
from hil.paper.launch_quality import SEEDS as QUALITY_SEEDS
from hil.paper.launch_quality import launch_quality, quality_table
from hil.run.closedloop import ClosedLoopTrace, run_closed_loop
from hil.scenario.load import load_scenario

FAIL_MM = 0.05
SPEED_SCENARIO = "launch_flat"  # the scenario of the speed runs and of the codec's frames
SLIP_STATES = (TcuState.LAUNCH, TcuState.LOCKUP)


DEV_EXTRA = "dev"
"""The extra of clutch-hil (pyproject) that brings the bench's reference solvers."""


def missing_modules(cvxpy: bool = True) -> list[str]:
    """The bench's optional modules (of the `DEV_EXTRA` extra) that cannot be imported: daqp
    (the exact MPC reference) always, cvxpy unless skipped."""
    import importlib

    missing = []
    for name in ("daqp", "cvxpy") if cvxpy else ("daqp",):
        try:
            importlib.import_module(name)
        except ImportError:
            missing.append(name)
    return missing


@dataclass(frozen=True)
class BenchConfig:
    scenario: str = "repeated_launches"
    seed: int = 1
    cvxpy: bool = True
    runs: bool = True
    """Also measure `hil sim` and the lockstep three-process run as multiples of real time."""
    speed_runs: int = SPEED_RUNS
    """Runs of each of them; the factors are the medians."""
    user: bool = True
    """Also time whole commands as a user waits for them (`hil.paper.bench_user`): hil sim and
    hil report as processes, the faults campaign, the memory of hil decode of a long log."""
    quality_seeds: tuple[int, ...] = QUALITY_SEEDS
    """Seeds of the launch_quality section (empty: no section)."""
    memory: bool = True
    """Also measure the peak memory of an hour of `hil sim` and of a flooded run (minutes)."""

    def __post_init__(self) -> None:
        seeds = self.quality_seeds
        if not (isinstance(seeds, tuple) and all(isinstance(x, int) for x in seeds)):
            raise ValueError(f"BenchConfig.quality_seeds must be a tuple of ints, got {seeds!r}")
        if not (isinstance(self.speed_runs, int) and self.speed_runs >= 1):
            raise ValueError(
                f"BenchConfig.speed_runs must be an integer >= 1, got {self.speed_runs!r}"
            )


@dataclass
class ClosedLoopData:
    trace: ClosedLoopTrace
    inputs: list[TcuInputs]
    tcu_params: TcuParams


def closed_loop_data(scenario_name: str, seed: int) -> ClosedLoopData:
    scenario = load_scenario(scenario_name)
    inputs: list[TcuInputs] = []

    def record(_t: float, x: TcuInputs) -> TcuInputs:
        inputs.append(x)
        return x

    trace = run_closed_loop(scenario, seed=seed, input_hook=record)
    return ClosedLoopData(trace, inputs, scenario.tcu)


def replay_tcu(data: ClosedLoopData) -> tuple[list[float], list[MpcStepData]]:
    """Step times of a fresh TcuApp on the recorded inputs, and the MPC problems it solved."""
    app = TcuApp(data.tcu_params)
    times: list[float] = []
    problems: list[MpcStepData] = []
    solved = None
    for x in data.inputs:
        t0 = time.perf_counter_ns()
        app.step(x)
        times.append((time.perf_counter_ns() - t0) / 1000.0)
        problem = app.last_mpc_problem
        if problem is not None and problem is not solved:
            problems.append(problem)
            solved = problem
    return times, problems


def ident_windows(
    data: ClosedLoopData,
) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, float]]:
    """Sliding windows of slip-phase samples of each launch: (x, slip, torque estimate, truth)."""
    tr = data.trace
    p = data.tcu_params
    slip_phase = np.isin(tr.state, [int(s) for s in SLIP_STATES])
    x = tr.meas_throwout_mm
    slip = tr.meas_engine_speed_rad_s - tr.meas_clutch_speed_rad_s
    torque = tr.clutch_torque_estimate_nm
    windows = []
    starts = np.flatnonzero(slip_phase & ~np.r_[False, slip_phase[:-1]])
    for s in starts:
        e = s
        while e < len(slip_phase) and slip_phase[e]:
            e += 1
        for end in range(s + p.ident.slot_samples, e + 1, p.ident.slot_samples):
            lo = max(s, end - p.ident.window_samples)
            windows.append(
                (x[lo:end], slip[lo:end], torque[lo:end], float(tr.true_kisspoint_mm[end - 1]))
            )
    return windows


def bench_ident(data: ClosedLoopData) -> dict[str, Any]:
    p = data.tcu_params
    ident, clutch = p.ident, p.clutch_map
    t_tr, t_lm, err_tr, err_lm, iters = [], [], [], [], []
    skipped = 0
    for x, slip, torque, truth in ident_windows(data):
        for start in (ident.lower_mm, ident.upper_mm):
            t0 = time.perf_counter_ns()
            tr = trust_region_kisspoint(x, slip, torque, start, ident, clutch)
            t1 = time.perf_counter_ns()
            if tr.status in (IdentStatus.INSUFFICIENT_EXCITATION, IdentStatus.NO_DATA):
                skipped += 1
                continue
            lm = lm_kisspoint(x, slip, torque, start, clutch, params=ident)
            t2 = time.perf_counter_ns()
            t_tr.append((t1 - t0) / 1000.0)
            t_lm.append((t2 - t1) / 1000.0)
            err_tr.append(tr.estimate_mm - truth)
            err_lm.append(lm.estimate_mm - truth)
            iters.append(tr.iterations)
    e_tr, e_lm = np.asarray(err_tr), np.asarray(err_lm)
    return {
        "ident_tr": summarize_us(t_tr),
        "ident_lm": summarize_us(t_lm),
        "ident_rmse_mm_tr": float(np.sqrt(np.mean(e_tr**2))),
        "ident_rmse_mm_lm": float(np.sqrt(np.mean(e_lm**2))),
        "ident_iterations_max": int(max(iters)),
        "ident_failures_tr": int(np.count_nonzero(np.abs(e_tr) > FAIL_MM)),
        "ident_failures_lm": int(np.count_nonzero(np.abs(e_lm) > FAIL_MM)),
        "ident_trials": len(e_tr),
        "ident_windows_without_excitation": skipped,
    }


def bench_mpc(problems: list[MpcStepData], params: TcuParams, cvxpy: bool) -> dict[str, Any]:
    driveline, mpc_params = params.driveline_params(), params.mpc
    qps = build_qps(problems, driveline, mpc_params)
    t_osqp, u_osqp, fallback = time_osqp(problems, driveline, mpc_params)
    t_exact, u_exact = time_exact(qps)
    ok = ~np.asarray(fallback, dtype=bool)
    err = np.max(np.abs(u_osqp - u_exact), axis=1)
    out: dict[str, Any] = {
        "mpc_osqp": summarize_us(t_osqp),
        "mpc_exact": summarize_us(t_exact),
        "mpc_max_first_move_error_nm": float(np.max(err[ok])) if ok.any() else None,
        "mpc_osqp_fallbacks": int(np.count_nonzero(~ok)),
        "mpc_qp_count": len(qps),
    }
    if cvxpy:
        t_cvx, u_cvx = time_cvxpy(qps)
        out["mpc_cvxpy"] = summarize_us(t_cvx)
        out["mpc_cvxpy_max_first_move_error_nm"] = float(np.max(np.abs(u_cvx - u_exact)))
    return out


def machine() -> dict[str, Any]:
    import osqp

    return {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpus": os.cpu_count(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "osqp": getattr(osqp, "__version__", "?"),
        "load_average_1min": os.getloadavg()[0],
    }


def run_bench(
    config: BenchConfig, workdir: Path, say: Callable[[str], None] = print
) -> dict[str, Any]:
    say(f"closed loop: {config.scenario}, seed {config.seed}")
    data = closed_loop_data(config.scenario, config.seed)
    say(f"  {len(data.inputs)} steps; replaying the TCU")
    times, problems = replay_tcu(data)
    results: dict[str, Any] = {"tcu_step": summarize_us(times), "tcu_steps": len(times)}
    say(f"  {len(problems)} MPC problems: OSQP, daqp{', cvxpy' if config.cvxpy else ''}")
    results.update(bench_mpc(problems, data.tcu_params, config.cvxpy))
    say("  identification windows: trust region and Levenberg-Marquardt from both bounds")
    results.update(bench_ident(data))
    if config.runs:
        say(f"  hil sim and the lockstep three-process run, {config.speed_runs} runs each")
        speed, bus_log = bench_runs(SPEED_SCENARIO, config.seed, workdir, config.speed_runs)
        results.update(speed)
    else:
        bus_log = sim_bus_log(SPEED_SCENARIO, config.seed, workdir)
    say("  one frame through the protocol (Sender.message + Receiver.accept)")
    results.update(codec_us_per_frame(logged_frames(bus_log)))
    results.update(secoc_us_per_frame(logged_frames(bus_log)))
    say("  hil --help")
    results.update(cli_help_s())
    if config.user:
        _bench_user(results, workdir, say)
    if config.quality_seeds:
        say(f"  launch quality: hil sim, seeds {list(config.quality_seeds)}")
        results["launch_quality"] = launch_quality(
            workdir / "quality", seeds=config.quality_seeds, say=say
        )
    if config.memory:
        say("  memory: an hour of repeated_launches in hil sim, 7 s under a 100 kHz flood")
        results.update(memory_runs(workdir))
    results["scenario"] = config.scenario
    results["seed"] = config.seed
    results["machine"] = machine()
    return results


def _bench_user(results: dict[str, Any], workdir: Path, say: Callable[[str], None]) -> None:
    from hil.paper import bench_user

    say(f"  hil sim {bench_user.USER_SCENARIO} and hil report as processes")
    results.update(bench_user.bench_commands(workdir))
    say("  hil campaign faults --workers 2")
    results.update(bench_user.bench_campaign(workdir))
    say(f"  hil decode of a {bench_user.DECODE_LOG_MB} MB log: peak memory")
    results.update(bench_user.bench_decode_memory(workdir))


def table(results: dict[str, Any]) -> str:
    rows = ["| item | median [us] | p99 [us] |", "|---|---:|---:|"]
    for key in ("tcu_step", "mpc_osqp", "mpc_exact", "mpc_cvxpy", "ident_tr", "ident_lm"):
        if key in results:
            rows.append(
                f"| {key} | {results[key]['median_us']:.1f} | {results[key]['p99_us']:.1f} |"
            )
    rows.append("")
    runs = results.get("speed_runs")
    notes = {
        "sim_realtime_factor": f" (median of {runs} runs)",
        "lockstep_realtime_factor": f" (median of {runs} runs)",
        "codec_us_per_frame": f" (median of {results.get('codec_batches')} batch means)",
        "secoc_us_per_frame": " (MAC + verify, per authenticated frame)",
        "cli_help_s": f" (median of {len(results.get('cli_help_runs_s', ()))} runs)",
        "sim_command_s": f" (hil sim process, median of {results.get('command_runs')} runs)",
        "sim_command_no_figures_s": " (the same, --no-figures)",
        "report_s": " (hil report --no-figures process)",
        "campaign_cells_per_hour": f" ({results.get('campaign_cells')} cells in "
        f"{results.get('campaign_faults_s', 0):.1f} s)",
        "decode_peak_rss_mb": f" (hil decode of a {results.get('decode_log_mb', 0):.0f} MB log)",
        "peak_rss_mb_1h": f" ({results.get('peak_rss_mb_1h_command')})",
        "peak_rss_mb_flood": f" ({results.get('peak_rss_mb_flood_command')})",
    }
    for key in (
        "mpc_max_first_move_error_nm",
        "mpc_osqp_fallbacks",
        "mpc_qp_count",
        "ident_rmse_mm_tr",
        "ident_rmse_mm_lm",
        "ident_iterations_max",
        "ident_failures_tr",
        "ident_failures_lm",
        "ident_trials",
        "sim_realtime_factor",
        "lockstep_realtime_factor",
        "codec_us_per_frame",
        "secoc_us_per_frame",
        "cli_help_s",
        "sim_command_s",
        "sim_command_no_figures_s",
        "report_s",
        "report_figures_s",
        "campaign_cells_per_hour",
        "decode_peak_rss_mb",
        "peak_rss_mb_1h",
        "peak_rss_mb_flood",
    ):
        if key in results:
            v = results[key]
            text = f"{key:32s} {v:.4g}" if isinstance(v, float) else f"{key:32s} {v}"
            rows.append(text + notes.get(key, ""))
    if "launch_quality" in results:
        rows += ["", "launch_quality (hil sim, bus logs decoded with the DBC):"]
        rows.append(quality_table(results["launch_quality"]))
    return "\n".join(rows)


def write_bench(results: dict[str, Any], path: str | os.PathLike[str]) -> None:
    Path(path).write_text(json.dumps(results, indent=2) + "\n")
