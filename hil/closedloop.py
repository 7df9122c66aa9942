"""Closed loop without CAN: plant, ECU firmware and TCU firmware stepped in the rig's order.

Per 10 ms step k (the lockstep order of the CAN rig, which only adds the bus quantisation):

1. the plant samples its sensors at t_k (`Plant.sample`);
2. the ECU steps with the crank speed, the pedal and the TCU's torque request of step k-1;
3. the TCU steps with the ECU's outputs of step k (actual torque, engine speed, driver demand)
   and the plant's sensor readings and driver inputs of step k - never the plant's truth;
4. the plant advances to t_k+1 with the ECU's actual torque and the TCU's throwout command.

`run_closed_loop` returns a `ClosedLoopTrace` of numpy arrays (one entry per step, at t_k);
`launch_metrics` measures each launch in it (engagement time, minimum engine speed, slip
acceleration at lock-up, jerk, dissipated energy, identification).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from firmware_sim.ecu import EcuFirmware, EcuInputs
from firmware_sim.ecu import TorqueRequestMode as EcuRequestMode
from firmware_sim.tcu.app import TcuApp
from firmware_sim.tcu.io import TcuInputs, TcuOutputs
from firmware_sim.tcu.params import TcuParams
from hil.metrics import LaunchMetrics, LaunchSignals, Series
from hil.metrics import launch_metrics as compute_launch_metrics
from hil.plant.plant import Plant, PlantInputs, PlantOutputs
from hil.scenario import Scenario, load_scenario
from hil.timing import StepTimer, TimingStats

__all__ = ["ClosedLoopTrace", "LaunchMetrics", "launch_metrics", "run_closed_loop", "tcu_inputs"]


def tcu_inputs(
    plant: PlantOutputs, ecu_torque_nm: float, ecu_speed_rad_s: float, driver_demand_nm: float
) -> TcuInputs:
    """The TCU's inputs from the plant's sensor readings and the ECU's outputs (no truth)."""
    return TcuInputs(
        engine_torque_nm=ecu_torque_nm,
        engine_speed_rad_s=ecu_speed_rad_s,
        driver_torque_demand_nm=driver_demand_nm,
        clutch_speed_rad_s=plant.clutch_speed_rad_s,
        wheel_speed_rad_s=plant.wheel_speed_rad_s,
        throwout_pos_mm=plant.throwout_pos_meas_mm,
        vehicle_speed_m_s=plant.vehicle_speed_m_s,
        load_torque_nm=plant.load_torque_nm,
        road_slope_rad=plant.road_slope_rad,
        accel_pedal_pct=plant.accel_pedal_pct,
        brake_pedal_pct=plant.brake_pedal_pct,
        launch_request=plant.launch_request,
    )


@dataclass(frozen=True)
class ClosedLoopTrace:
    """One closed-loop run: arrays with one entry per 10 ms step, sampled at t_k.

    Speeds [rad/s], torques [Nm], positions [mm]. ``true_*`` are the plant's truth (for
    evaluation only), ``meas_*`` the sensor readings the TCU saw. The engine torque is the ECU's
    actual torque applied over [t_k, t_k+1]; true_clutch_torque_nm is the plant's mean clutch
    torque over [t_k-1, t_k]. engine_torque_setpoint_nm is the MPC's engine-torque move (NaN
    when the MPC did not run).
    """

    scenario: str
    seed: int
    dt_s: float
    time_s: np.ndarray
    true_engine_speed_rad_s: np.ndarray
    meas_engine_speed_rad_s: np.ndarray
    true_clutch_speed_rad_s: np.ndarray
    meas_clutch_speed_rad_s: np.ndarray
    true_wheel_speed_rad_s: np.ndarray
    meas_wheel_speed_rad_s: np.ndarray
    true_slip_rad_s: np.ndarray
    true_vehicle_speed_m_s: np.ndarray
    true_vehicle_accel_m_s2: np.ndarray
    true_clutch_torque_nm: np.ndarray
    true_clutch_state: np.ndarray
    clutch_torque_setpoint_nm: np.ndarray
    clutch_torque_estimate_nm: np.ndarray
    engine_torque_nm: np.ndarray
    engine_torque_setpoint_nm: np.ndarray
    torque_request_nm: np.ndarray
    torque_request_mode: np.ndarray
    driver_demand_nm: np.ndarray
    throwout_cmd_mm: np.ndarray
    true_throwout_mm: np.ndarray
    meas_throwout_mm: np.ndarray
    true_kisspoint_mm: np.ndarray
    kisspoint_estimate_mm: np.ndarray
    engine_speed_ref_rad_s: np.ndarray
    clutch_speed_ref_rad_s: np.ndarray
    state: np.ndarray
    qp_status: np.ndarray
    qp_iterations: np.ndarray
    slack: np.ndarray
    fault: np.ndarray
    ident_slots: np.ndarray
    ident_window_samples: np.ndarray
    ident_iterations: np.ndarray
    ident_status: np.ndarray
    step_time_us: np.ndarray
    accel_pedal_pct: np.ndarray
    brake_pedal_pct: np.ndarray
    launch_request: np.ndarray
    true_clutch_energy_j: np.ndarray
    """Energy dissipated in the clutch since the start [J]."""
    true_vehicle_position_m: np.ndarray
    """Integrated true vehicle speed since the start [m] (negative: rolled back)."""
    stalled: bool
    first_stall_time_s: float
    min_engine_speed_rad_s: float
    timing: TimingStats
    scenario_description: str = ""
    extra: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def n_steps(self) -> int:
        return int(self.time_s.size)


def run_closed_loop(
    scenario: Scenario | str,
    seed: int | None = None,
    tcu_params: TcuParams | None = None,
    duration_s: float | None = None,
    input_hook: Callable[[float, TcuInputs], TcuInputs] | None = None,
) -> ClosedLoopTrace:
    """Run a scenario closed loop (plant + ECU + TCU, the rig's lockstep order, no CAN).

    scenario: a `Scenario` or a name/path for `load_scenario`. seed and duration_s default to
    the scenario's [run] section; tcu_params to its [tcu] section (defaults where absent).
    input_hook(time_s, inputs) -> inputs: fault injection, applied to the TCU's inputs of each
    step (e.g. `dataclasses.replace(inputs, ecu_valid=False)` for an ECU timeout).
    """
    if isinstance(scenario, str):
        scenario = load_scenario(scenario)
    if not isinstance(scenario, Scenario):
        raise ValueError(f"scenario must be a Scenario or a name, got {scenario!r}")
    seed = scenario.run.seed if seed is None else seed
    duration = scenario.run.duration_s if duration_s is None else duration_s
    if not (isinstance(duration, int | float) and math.isfinite(duration) and duration > 0.0):
        raise ValueError(f"duration_s={duration!r}: must be > 0")
    params = scenario.tcu if tcu_params is None else tcu_params
    plant_params = scenario.plant_params()
    if abs(plant_params.frame_s - params.dt_s) > 1e-12:
        raise ValueError(
            f"the plant's frame ({plant_params.frame_s} s) and the TCU's step "
            f"({params.dt_s} s) differ"
        )
    plant = Plant(plant_params, seed)
    ecu = EcuFirmware(scenario.ecu)
    tcu = TcuApp(params)
    timer = StepTimer()  # the closed loop is the TCU's node here: it measures the step
    n = round(duration / plant_params.frame_s)

    cols: dict[str, list] = {}

    def put(name: str, value: object) -> None:
        cols.setdefault(name, []).append(value)

    prev: TcuOutputs | None = None
    last = None
    for _ in range(n):
        out = plant.sample()
        truth = out.truth
        ecu_out = ecu.step(
            EcuInputs(
                engine_speed_rad_s=out.crank_speed_rad_s,
                accel_pedal_pct=out.accel_pedal_pct,
                torque_request_nm=0.0 if prev is None else prev.torque_request_nm,
                request_mode=(
                    EcuRequestMode.NONE
                    if prev is None
                    else EcuRequestMode(int(prev.torque_request_mode))
                ),
                request_valid=prev is not None,
            )
        )
        inputs = tcu_inputs(
            out,
            ecu_out.engine_torque_actual_nm,
            ecu_out.engine_speed_rad_s,
            ecu_out.driver_torque_demand_nm,
        )
        if input_hook is not None:
            inputs = input_hook(out.time_s, inputs)
        t0 = time.perf_counter_ns()
        tcu_out = tcu.step(inputs)
        step_us = (time.perf_counter_ns() - t0) / 1000.0
        timer.record(step_us)
        plant.advance(
            PlantInputs(
                engine_torque_nm=ecu_out.engine_torque_actual_nm,
                throwout_cmd_mm=tcu_out.throwout_cmd_mm,
            )
        )
        prev = tcu_out
        last = truth

        put("time_s", out.time_s)
        put("true_engine_speed_rad_s", truth.engine_speed_rad_s)
        put("meas_engine_speed_rad_s", out.crank_speed_rad_s)
        put("true_clutch_speed_rad_s", truth.clutch_speed_rad_s)
        put("meas_clutch_speed_rad_s", out.clutch_speed_rad_s)
        put("true_wheel_speed_rad_s", truth.wheel_speed_rad_s)
        put("meas_wheel_speed_rad_s", out.wheel_speed_rad_s)
        put("true_slip_rad_s", truth.slip_speed_rad_s)
        put("true_vehicle_speed_m_s", truth.vehicle_speed_m_s)
        put("true_vehicle_accel_m_s2", truth.vehicle_accel_m_s2)
        put("true_clutch_torque_nm", truth.clutch_torque_mean_nm)
        put("true_clutch_state", int(truth.clutch_state))
        put("clutch_torque_setpoint_nm", tcu_out.clutch_torque_setpoint_nm)
        put("clutch_torque_estimate_nm", tcu_out.clutch_torque_estimate_nm)
        put("engine_torque_nm", ecu_out.engine_torque_actual_nm)
        put("engine_torque_setpoint_nm", tcu.engine_torque_setpoint_nm)
        put("torque_request_nm", tcu_out.torque_request_nm)
        put("torque_request_mode", int(tcu_out.torque_request_mode))
        put("driver_demand_nm", ecu_out.driver_torque_demand_nm)
        put("throwout_cmd_mm", tcu_out.throwout_cmd_mm)
        put("true_throwout_mm", truth.throwout_pos_mm)
        put("meas_throwout_mm", out.throwout_pos_meas_mm)
        put("true_kisspoint_mm", truth.kiss_point_mm)
        put("kisspoint_estimate_mm", tcu_out.kisspoint_estimate_mm)
        put("engine_speed_ref_rad_s", tcu_out.engine_speed_ref_rad_s)
        put("clutch_speed_ref_rad_s", tcu_out.clutch_speed_ref_rad_s)
        put("state", int(tcu_out.state))
        put("qp_status", int(tcu_out.qp_status))
        put("qp_iterations", tcu_out.qp_iterations)
        put("slack", tcu_out.slack)
        put("fault", int(tcu_out.fault))
        put("ident_slots", tcu_out.ident_slots)
        put("ident_window_samples", tcu_out.ident_window_samples)
        put("ident_iterations", tcu_out.ident_iterations)
        put("ident_status", int(tcu_out.ident_status))
        put("step_time_us", step_us)
        put("accel_pedal_pct", out.accel_pedal_pct)
        put("brake_pedal_pct", out.brake_pedal_pct)
        put("launch_request", bool(out.launch_request))
        put("true_clutch_energy_j", truth.energy.clutch_slip_j)

    arrays = {k: np.asarray(v) for k, v in cols.items()}
    dt = plant_params.frame_s
    position = np.concatenate([[0.0], np.cumsum(arrays["true_vehicle_speed_m_s"][:-1]) * dt])
    final = plant.sample().truth if last is not None else None
    return ClosedLoopTrace(
        scenario=scenario.name,
        scenario_description=scenario.description,
        seed=int(seed),
        dt_s=dt,
        true_vehicle_position_m=position,
        stalled=bool(final.stalled) if final else False,
        first_stall_time_s=float(final.first_stall_time_s) if final else math.nan,
        min_engine_speed_rad_s=float(final.min_engine_speed_rad_s) if final else math.nan,
        timing=timer.stats,
        **arrays,
    )


def launch_metrics(trace: ClosedLoopTrace) -> list[LaunchMetrics]:
    """The figures of every launch in a trace (`hil.metrics`, the report's definitions)."""
    t = trace.time_s
    v = trace.true_vehicle_speed_m_s
    return compute_launch_metrics(
        LaunchSignals(
            dt_s=trace.dt_s,
            t_s=t,
            launch_request=trace.launch_request,
            clutch_state=trace.true_clutch_state,
            slip_rad_s=trace.true_slip_rad_s,
            vehicle_accel_m_s2=np.diff(v, prepend=v[:1]) / trace.dt_s,
            clutch_torque_nm=trace.true_clutch_torque_nm,
            kiss_true_mm=trace.true_kisspoint_mm,
            engine_speed=Series(t, trace.true_engine_speed_rad_s),
            kiss_estimate=Series(t, trace.kisspoint_estimate_mm),
            ident_slots=Series(t, trace.ident_slots),
            ident_iterations=Series(t, trace.ident_iterations),
            position_m=trace.true_vehicle_position_m,
        )
    )
