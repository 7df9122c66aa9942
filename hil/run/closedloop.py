"""Closed loop without CAN: plant, ECU firmware and TCU firmware stepped in the rig's order,
wired as on the bus.

Per 10 ms step k (the lockstep order of the CAN rig):

1. the plant advances to t_k with the inputs it holds (the ECU's actual torque and the TCU's
   throwout command of step k-1) and samples its sensors (`Plant.sample`);
2. the ECU steps with the crank speed, the pedal and the TCU's torque request of step k-1;
3. the TCU steps with the ECU's outputs of step k (actual torque, engine speed, driver demand)
   and the plant's sensor readings and driver inputs of step k - never the plant's truth.

Messages go between them as typed messages (`hil.protocol.messages`) through an `hil.node.inbox.Inbox` per
part with the DBC's receivers, cycle times and receive timeouts, and `hil.node.wiring` maps them to
the inputs, exactly as the node adapters do on the bus. Only the bus's quantisation is absent,
unless ``quantise``: then every message goes through the DBC codec as on the bus (saturated
sensors included), and the firmware sees what it sees in `hil sim`, frame by frame.

`run_closed_loop` returns a `ClosedLoopTrace` of numpy arrays (one entry per step, at t_k);
`launch_metrics` measures each launch in it (engagement time, minimum engine speed, slip
acceleration at lock-up, jerk, dissipated energy, identification).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from functools import cache
from typing import Any

import numpy as np

from firmware_sim.ecu import EcuFirmware
from firmware_sim.ecu.firmware import EcuOutputs
from firmware_sim.tcu.app import TcuApp
from firmware_sim.tcu.io import TcuInputs, TcuOutputs
from firmware_sim.tcu.params import TcuParams
from hil.analysis.metrics import LaunchMetrics, LaunchSignals, Series
from hil.analysis.metrics import launch_metrics as compute_launch_metrics
from hil.node.inbox import Inbox
from hil.node.timing import StepTimer, TimingStats
from hil.node.wiring import (
    SATURATED,
    ecu_inputs_of,
    ecu_status,
    limp_home_ramp,
    plant_frames,
    plant_inputs_of,
    tcu_inputs_of,
    tcu_messages,
)
from hil.plant.plant import Plant, PlantInputs, PlantOutputs
from hil.protocol import Protocol
from hil.protocol.messages import CanMessage
from hil.protocol.protocol import require_rig_tick
from hil.protocol.roles import Role
from hil.protocol.timebase import TICK
from hil.scenario.load import Scenario, load_scenario

__all__ = ["ClosedLoopTrace", "LaunchMetrics", "MessageHook", "launch_metrics", "run_closed_loop"]

ROLES = tuple(r.node for r in (Role.PLANT, Role.ECU, Role.TCU))

#: ``hook(role, time_s, message) -> message or None``: alter or drop (None) a message on its way
#: to the part `role` (ECU, TCU, PLANT) - fault injection, as `hil.run.sim.simulate`'s hooks.
MessageHook = Callable[[str, float, CanMessage], CanMessage | None]


@cache
def _protocol() -> Protocol:
    """The DBC: receivers, cycle times (timeouts) and, with ``quantise``, the codec."""
    return require_rig_tick(Protocol())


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
    kisspoint_used_mm: np.ndarray
    friction_scale: np.ndarray
    true_friction_scale: np.ndarray
    vehicle_mass_kg: np.ndarray
    true_vehicle_mass_kg: np.ndarray
    vehicle_mass_std_kg: np.ndarray
    model_mass_kg: np.ndarray
    learn_state: np.ndarray
    true_wheel_held: np.ndarray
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


class _Bus:
    """Delivers typed messages to the inboxes of their DBC receivers, stamped with each
    receiver's clock (the time of its latest step, as a node stamps what it receives)."""

    def __init__(self, protocol: Protocol, hook: MessageHook | None, quantise: bool) -> None:
        self.protocol = protocol
        self.hook = hook
        self.quantise = quantise
        self.clock = dict.fromkeys(ROLES, 0.0)
        self.inboxes = {
            role: Inbox(
                {n: protocol.spec(n).cycle_time_s for n in protocol.received_by(role) if n != TICK}
            )
            for role in ROLES
        }
        self._receivers = {
            name: [r for r in ROLES if r in spec.receivers] for name, spec in protocol.specs.items()
        }

    def deliver(self, messages: Iterable[CanMessage], sent_s: float) -> None:
        """`messages` sent at step time `sent_s` (what a hook is told)."""
        for message in messages:
            if self.quantise:
                codec = self.protocol.codec_of(message)
                data = codec.encode_message(message, 0, saturate=message.NAME in SATURATED)
                message = codec.decode(data)[0]
            for role in self._receivers[message.NAME]:
                received = message if self.hook is None else self.hook(role, sent_s, message)
                if received is not None:
                    self.inboxes[role].put(message.NAME, received, self.clock[role])

    def step(self, role: str, now_s: float) -> Inbox:
        """The inbox of `role` at its step at `now_s` (timeouts supervised)."""
        self.clock[role] = now_s
        inbox = self.inboxes[role]
        inbox.supervise(now_s)
        return inbox


@dataclass
class _Step:
    """What one step produced, for the trace."""

    out: PlantOutputs
    ecu: EcuOutputs
    tcu: TcuOutputs
    engine_torque_setpoint_nm: float
    step_us: float
    """Wall time of the TCU's step, measured here as a node measures it."""


class _Loop:
    """Plant, ECU and TCU with their held inputs, stepped in the rig's lockstep order."""

    def __init__(self, scenario: Scenario, seed: int, params: TcuParams, bus: _Bus) -> None:
        plant_params = scenario.plant_params()
        self.dt_s = plant_params.frame_s
        self.plant = Plant(plant_params, seed)
        self.ecu = EcuFirmware(scenario.ecu)
        self.tcu = TcuApp(params)
        self.bus = bus
        self.timer = StepTimer()  # the closed loop is the TCU's node here: it measures the step
        self.last_step_us = 0.0
        self.held_plant = PlantInputs(0.0, plant_params.actuator.initial_position_mm)
        self.limp_home = limp_home_ramp(plant_params.actuator, plant_params.frame_s)
        self.held_speed_rad_s = scenario.ecu.idle_speed_rad_s

    def advance_plant(self, k: int) -> None:
        """The plant's inputs at step k (the replies of step k-1) held over its next frame."""
        inbox = self.bus.step("PLANT", k * self.dt_s)
        self.held_plant = plant_inputs_of(inbox, self.held_plant, self.limp_home)
        self.plant.advance(self.held_plant)

    def step(self, k: int, input_hook: Callable[[float, TcuInputs], TcuInputs] | None) -> _Step:
        t = k * self.dt_s
        if k > 0:
            self.advance_plant(k)
        else:
            self.bus.step("PLANT", t)
        out = self.plant.sample()
        self.bus.deliver(plant_frames(out), t)
        inputs = ecu_inputs_of(self.bus.step("ECU", t), self.held_speed_rad_s)
        self.held_speed_rad_s = inputs.engine_speed_rad_s
        ecu_out = self.ecu.step(inputs)
        self.bus.deliver([ecu_status(ecu_out)], t)
        tcu_in = tcu_inputs_of(self.bus.step("TCU", t))
        if input_hook is not None:
            tcu_in = input_hook(out.time_s, tcu_in)
        t0 = time.perf_counter_ns()
        tcu_out = self.tcu.step(tcu_in)
        step_us = (time.perf_counter_ns() - t0) / 1000.0
        self.timer.record(step_us)
        # TCU_Diag reports the previous step's time, as a node does
        self.bus.deliver(tcu_messages(tcu_out, k, self.last_step_us, 0), t)
        self.last_step_us = step_us
        return _Step(out, ecu_out, tcu_out, self.tcu.engine_torque_setpoint_nm, step_us)


def run_closed_loop(
    scenario: Scenario | str,
    seed: int | None = None,
    tcu_params: TcuParams | None = None,
    duration_s: float | None = None,
    input_hook: Callable[[float, TcuInputs], TcuInputs] | None = None,
    *,
    message_hook: MessageHook | None = None,
    quantise: bool = False,
) -> ClosedLoopTrace:
    """Run a scenario closed loop (plant + ECU + TCU, the rig's lockstep order, no CAN).

    scenario: a `Scenario` or a name/path for `load_scenario`. seed and duration_s default to
    the scenario's [run] section; tcu_params to its [tcu] section (defaults where absent).
    input_hook(time_s, inputs) -> inputs: fault injection, applied to the TCU's inputs of each
    step (e.g. `dataclasses.replace(inputs, ecu_valid=False)` for an ECU timeout).
    message_hook(role, time_s, message): alters or drops messages on their way to a part (its
    inputs then time out as on the bus). quantise: messages through the DBC codec as on the bus.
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
    loop = _Loop(scenario, seed, params, _Bus(_protocol(), message_hook, quantise))
    n = round(duration / plant_params.frame_s)
    cols: dict[str, list] = {}
    for k in range(n):
        _record(cols, loop.step(k, input_hook))
    loop.advance_plant(n)
    final = loop.plant.sample().truth
    arrays: dict[str, Any] = {k: np.asarray(v) for k, v in cols.items()}  # the array fields
    dt = plant_params.frame_s
    position = np.concatenate([[0.0], np.cumsum(arrays["true_vehicle_speed_m_s"][:-1]) * dt])
    return ClosedLoopTrace(
        scenario=scenario.name,
        scenario_description=scenario.description,
        seed=int(seed),
        dt_s=dt,
        true_vehicle_position_m=position,
        stalled=bool(final.stalled),
        first_stall_time_s=float(final.first_stall_time_s),
        min_engine_speed_rad_s=float(final.min_engine_speed_rad_s),
        timing=loop.timer.stats,
        **arrays,
    )


def _record(cols: dict[str, list], step: _Step) -> None:
    out, truth, ecu_out, tcu_out = step.out, step.out.truth, step.ecu, step.tcu
    row = {
        "time_s": out.time_s,
        "true_engine_speed_rad_s": truth.engine_speed_rad_s,
        "meas_engine_speed_rad_s": out.crank_speed_rad_s,
        "true_clutch_speed_rad_s": truth.clutch_speed_rad_s,
        "meas_clutch_speed_rad_s": out.clutch_speed_rad_s,
        "true_wheel_speed_rad_s": truth.wheel_speed_rad_s,
        "meas_wheel_speed_rad_s": out.wheel_speed_rad_s,
        "true_slip_rad_s": truth.slip_speed_rad_s,
        "true_vehicle_speed_m_s": truth.vehicle_speed_m_s,
        "true_vehicle_accel_m_s2": truth.vehicle_accel_m_s2,
        "true_clutch_torque_nm": truth.clutch_torque_mean_nm,
        "true_clutch_state": int(truth.clutch_state),
        "clutch_torque_setpoint_nm": tcu_out.clutch_torque_setpoint_nm,
        "clutch_torque_estimate_nm": tcu_out.clutch_torque_estimate_nm,
        "engine_torque_nm": ecu_out.engine_torque_actual_nm,
        "engine_torque_setpoint_nm": step.engine_torque_setpoint_nm,
        "torque_request_nm": tcu_out.torque_request_nm,
        "torque_request_mode": int(tcu_out.torque_request_mode),
        "driver_demand_nm": ecu_out.driver_torque_demand_nm,
        "throwout_cmd_mm": tcu_out.throwout_cmd_mm,
        "true_throwout_mm": truth.throwout_pos_mm,
        "meas_throwout_mm": out.throwout_pos_meas_mm,
        "true_kisspoint_mm": truth.kiss_point_mm,
        "kisspoint_estimate_mm": tcu_out.kisspoint_estimate_mm,
        "kisspoint_used_mm": tcu_out.kisspoint_used_mm,
        "friction_scale": tcu_out.friction_scale,
        "true_friction_scale": truth.friction_scale,
        "vehicle_mass_kg": tcu_out.vehicle_mass_kg,
        "true_vehicle_mass_kg": truth.vehicle_mass_kg,
        "vehicle_mass_std_kg": tcu_out.vehicle_mass_std_kg,
        "model_mass_kg": tcu_out.model_mass_kg,
        "learn_state": int(tcu_out.learn_state),
        "true_wheel_held": bool(truth.wheel_held),
        "engine_speed_ref_rad_s": tcu_out.engine_speed_ref_rad_s,
        "clutch_speed_ref_rad_s": tcu_out.clutch_speed_ref_rad_s,
        "state": int(tcu_out.state),
        "qp_status": int(tcu_out.qp_status),
        "qp_iterations": tcu_out.qp_iterations,
        "slack": tcu_out.slack,
        "fault": int(tcu_out.fault),
        "ident_slots": tcu_out.ident_slots,
        "ident_window_samples": tcu_out.ident_window_samples,
        "ident_iterations": tcu_out.ident_iterations,
        "ident_status": int(tcu_out.ident_status),
        "step_time_us": step.step_us,
        "accel_pedal_pct": out.accel_pedal_pct,
        "brake_pedal_pct": out.brake_pedal_pct,
        "launch_request": bool(out.launch_request),
        "true_clutch_energy_j": truth.energy.clutch_slip_j,
    }
    for key, value in row.items():
        cols.setdefault(key, []).append(value)


def launch_metrics(trace: ClosedLoopTrace) -> list[LaunchMetrics]:
    """The figures of every launch in a trace (`hil.analysis.metrics`, the report's definitions)."""
    t = trace.time_s
    return compute_launch_metrics(
        LaunchSignals(
            dt_s=trace.dt_s,
            t_s=t,
            launch_request=trace.launch_request,
            clutch_state=trace.true_clutch_state,
            slip_rad_s=trace.true_slip_rad_s,
            vehicle_accel_m_s2=trace.true_vehicle_accel_m_s2,
            clutch_torque_nm=trace.true_clutch_torque_nm,
            kiss_true_mm=trace.true_kisspoint_mm,
            engine_speed=Series(t, trace.true_engine_speed_rad_s),
            kiss_estimate=Series(t, trace.kisspoint_estimate_mm),
            ident_slots=Series(t, trace.ident_slots),
            ident_iterations=Series(t, trace.ident_iterations),
            position_m=trace.true_vehicle_position_m,
            kiss_used=Series(t, trace.kisspoint_used_mm),
            friction_scale=Series(t, trace.friction_scale),
            true_friction_scale=trace.true_friction_scale,
            mass_estimate=Series(t, trace.vehicle_mass_kg),
            mass_std=Series(t, trace.vehicle_mass_std_kg),
            true_mass_kg=trace.true_vehicle_mass_kg,
        )
    )
