"""The records of a reproduction: runs, statistics, batches, sequences, the closed loop, the
figures and the table (plain frozen dataclasses, written to results.json as they are)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hil.paper.config import PaperFigure, ReproduceConfig

__all__ = [
    "AxisInfo",
    "ClosedLoopResult",
    "FigureInfo",
    "LaunchQuantities",
    "MethodStats",
    "ReproduceResult",
    "RunRecord",
    "SequenceRecord",
    "SequenceSummary",
    "SettingBatch",
    "TableRow",
]


@dataclass(frozen=True)
class RunRecord:
    """One slip phase identified from one start by both methods.

    trial: index in the batch; start_mm: the worst-case start [mm]; kiss_true_mm: the truth
    [mm]; ramp_end_mm: end of the throwout ramp [mm]; start_flat: the objective is flat at the
    start (no usable sample beyond it: zero gradient); tr_* (the firmware's trust region),
    a1_* (Algorithm 1 as written, `hil.paper.algorithm1`), lm_* (Levenberg-Marquardt):
    estimate [mm], iterations (TR, A1: subproblems (19) whose step was tried; LM: Jacobian
    evaluations), status; tr_settle_iterations: first iteration after which every TR iterate is
    within tolerance_mm of the final estimate; tr_history_mm / a1_history_mm: the iterates [mm];
    a1_choice_estimates_mm: Algorithm 1's estimate for each choice of `algorithm1.RADIUS_CHOICES` (where
    in the intervals of step 8.3 the radius goes) [mm].
    """

    trial: int
    start_mm: float
    kiss_true_mm: float
    ramp_end_mm: float
    start_flat: bool
    tr_estimate_mm: float
    tr_iterations: int
    tr_status: str
    tr_settle_iterations: int
    tr_history_mm: tuple[float, ...]
    a1_estimate_mm: float
    a1_iterations: int
    a1_status: str
    a1_history_mm: tuple[float, ...]
    a1_choice_estimates_mm: tuple[float, ...]
    lm_estimate_mm: float
    lm_iterations: int
    lm_function_evals: int
    lm_status: str

    @property
    def tr_error_mm(self) -> float:
        return self.tr_estimate_mm - self.kiss_true_mm

    @property
    def a1_error_mm(self) -> float:
        return self.a1_estimate_mm - self.kiss_true_mm

    @property
    def lm_error_mm(self) -> float:
        return self.lm_estimate_mm - self.kiss_true_mm


@dataclass(frozen=True)
class MethodStats:
    """Accuracy and effort of one method over a set of runs.

    n: runs; rmse_mm: root mean square error of the final estimates [mm]; max_abs_error_mm
    [mm]; failures: runs with |error| > tolerance [-]; iterations_median / iterations_max:
    iterations per run [-] (None where not counted); iterations_min: the fewest [-];
    success_iterations: iterations (min, median, max) over the runs that did not fail (None
    when every run failed or iterations are not counted).
    """

    n: int
    rmse_mm: float
    max_abs_error_mm: float
    failures: int
    iterations_median: float | None
    iterations_max: int | None
    iterations_min: int | None = None
    success_iterations: tuple[int, float, int] | None = None


@dataclass(frozen=True)
class SettingBatch:
    """The batch of one paper figure: per-start and pooled statistics and every run.

    tr / a1 / lm: the firmware's trust region, Algorithm 1 as written, Levenberg-Marquardt;
    *_failures_from_flat_start: failures of runs that start on a flat objective;
    lm_failures_at_start: LM failures that end exactly at their start; a1_choice_failures:
    Algorithm 1's failures for each choice of `algorithm1.RADIUS_CHOICES` (label -> failures);
    tr_a1_differ / tr_a1_differ_flat: runs where the firmware's and Algorithm 1's estimates
    differ by more than tolerance_mm, and of those the runs that start on a flat objective.
    """

    figure: PaperFigure
    runs: tuple[RunRecord, ...]
    tr: MethodStats
    lm: MethodStats
    tr_by_start: dict[str, MethodStats]
    lm_by_start: dict[str, MethodStats]
    tr_settle: MethodStats
    tr_all_converged: bool
    lm_failures_from_flat_start: int
    lm_failures_at_start: int
    a1: MethodStats
    a1_by_start: dict[str, MethodStats]
    a1_all_converged: bool
    a1_failures_from_flat_start: int
    a1_choice_failures: dict[str, int]
    tr_a1_differ: int
    tr_a1_differ_flat: int


@dataclass(frozen=True)
class SequenceRecord:
    """One sequence of engagements from one start (index 0 of each tuple = engagement 1).

    kiss_true_mm: truth per engagement [mm]; tr_estimates_mm: the streaming identifier's
    estimate at the end of each engagement [mm]; tr_iterations: its TR iterations summed over
    the engagement's slots; tr_slot_runs / tr_slots_updated: slots run and slots whose result
    updated the estimate; a1_estimates_mm / a1_iterations and lm_estimates_mm / lm_iterations:
    Algorithm 1 as written and LM, each warm-started from its own previous estimate, one run
    per engagement.
    """

    sequence: int
    start_mm: float
    kiss_true_mm: tuple[float, ...]
    ramp_end_mm: tuple[float, ...]
    tr_estimates_mm: tuple[float, ...]
    tr_iterations: tuple[int, ...]
    tr_slot_runs: tuple[int, ...]
    tr_slots_updated: tuple[int, ...]
    a1_estimates_mm: tuple[float, ...]
    a1_iterations: tuple[int, ...]
    lm_estimates_mm: tuple[float, ...]
    lm_iterations: tuple[int, ...]


@dataclass(frozen=True)
class SequenceSummary:
    """Errors after every engagement of every sequence (both starts pooled)."""

    figure: PaperFigure
    records: tuple[SequenceRecord, ...]
    tr: MethodStats
    lm: MethodStats
    tr_after_first: MethodStats
    lm_after_first: MethodStats
    a1: MethodStats
    a1_after_first: MethodStats


@dataclass(frozen=True)
class LaunchQuantities:
    """What Figs. 5-6 show, measured on the closed-loop launch's decoded bus log (None: no
    sample). Slip phase: HIL_Truth.ClutchState = slipping; after lock-up: from the first locked
    sample on.

    engine_torque_*_nm: ECU_EngineStatus.EngineTorqueActual range [Nm];
    request_step_max_nm / request_steps_over_limit / request_steps: the largest change of
    TCU_EngineTorqueReq.TorqueRequest between consecutive steps with a request active, the
    changes above the paper's 20 Nm, and the changes counted [Nm, -, -];
    engine_torque_step_max_nm: the largest change of EngineTorqueActual per step [Nm];
    setpoint_*_nm: TCU_ControlStatus.ClutchTorqueSetpoint range [Nm];
    request_time_s: the first rising edge of DRIVER_Input.LaunchRequest [s]; lockup_time_s:
    the first locked sample [s]; engagement_time_s: their difference [s]; setpoint_full_after_s: time from lock-up to the
    set-point at the paper's T_fc^max [s]; throwout_after_full_mm: the median measured throwout
    position from then on [mm]; x_cls_mm: the plant's x_cls [mm];
    estimate_rms_nm / estimate_max_nm / slip_samples: |ClutchTorqueEstimate - TrueClutchTorque|
    over the slip phase [Nm, Nm, -];
    engine_speed_*_rad_s: EngineSpeed range [rad/s]; clutch_speed_min_rad_s: the lowest measured
    ClutchSpeed [rad/s] and clutch_speed_noise_rad_s its sensor's noise std [rad/s];
    speed_ref_rms_rad_s / speed_ref_max_rad_s: |ClutchSpeed - ClutchSpeedRef| over the slip
    phase [rad/s]; slip_max_after_lockup_rad_s: max |HIL_Truth.SlipSpeed| after lock-up
    [rad/s]; stays_locked: ClutchState locked at every sample after lock-up.
    """

    engine_torque_min_nm: float | None
    engine_torque_max_nm: float | None
    request_step_max_nm: float | None
    request_steps_over_limit: int
    request_steps: int
    engine_torque_step_max_nm: float | None
    setpoint_min_nm: float | None
    setpoint_max_nm: float | None
    request_time_s: float | None
    lockup_time_s: float | None
    setpoint_full_after_s: float | None
    throwout_after_full_mm: float | None
    x_cls_mm: float
    estimate_rms_nm: float | None
    estimate_max_nm: float | None
    slip_samples: int
    engine_speed_min_rad_s: float | None
    engine_speed_max_rad_s: float | None
    clutch_speed_min_rad_s: float | None
    clutch_speed_noise_rad_s: float
    speed_ref_rms_rad_s: float | None
    speed_ref_max_rad_s: float | None
    slip_max_after_lockup_rad_s: float | None
    stays_locked: bool | None

    @property
    def engagement_time_s(self) -> float | None:
        if self.request_time_s is None or self.lockup_time_s is None:
            return None
        return self.lockup_time_s - self.request_time_s


@dataclass(frozen=True)
class ClosedLoopResult:
    """The closed-loop launch: status "ok", "skipped" or "failed", and what it produced."""

    status: str
    message: str
    scenario: str
    run_dir: str | None = None
    metrics: dict[str, Any] | None = None
    figures: tuple[str, ...] = ()
    signal_samples: dict[str, int] | None = None
    steps: int | None = None
    wall_s: float | None = None
    kisspoint_initial_mm: float | None = None
    quantities: LaunchQuantities | None = None


@dataclass(frozen=True)
class AxisInfo:
    title: str
    xlabel: str
    ylabel: str
    legend: tuple[str, ...]


@dataclass(frozen=True)
class FigureInfo:
    """A written figure: file name, title, axes and figure-level legend (read from the Figure)."""

    name: str
    title: str
    axes: tuple[AxisInfo, ...]
    legend: tuple[str, ...] = ()


@dataclass(frozen=True)
class TableRow:
    """One row of results.md: what, the paper's statement, ours, verdict and why."""

    item: str
    paper: str
    measured: str
    verdict: str
    why: str


@dataclass(frozen=True)
class ReproduceResult:
    out_dir: Path
    config: ReproduceConfig
    batches: tuple[SettingBatch, ...]
    sequences: tuple[SequenceSummary, ...]
    closed_loop: ClosedLoopResult
    figures: tuple[FigureInfo, ...]
    table: tuple[TableRow, ...]
    files: tuple[str, ...]
