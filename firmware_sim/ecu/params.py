"""ECU parameters. Pure data, no CAN. (The torque-request mode is `firmware_sim.values`.)"""

from __future__ import annotations

import math
from dataclasses import dataclass
from itertools import pairwise

from firmware_sim._checks import (
    require,
    require_fields_finite,
    require_non_negative,
    require_positive,
    require_ranges,
    with_ranges,
)
from firmware_sim.timebase import STEP_S
from firmware_sim.values import TorqueRequestMode  # re-exported for compatibility

__all__ = ["EcuParams", "TorqueRequestMode"]

# Driver demand map of a compact petrol engine: rows = pedal [%], columns = engine speed [rad/s].
# Pedal 0 % is the closed-throttle drag; 100 % the full-load curve (max 320 Nm); part pedal falls
# with speed, so a free-revving engine settles at a moderate speed instead of at the limiter.
DEFAULT_PEDAL_BREAKPOINTS_PCT: tuple[float, ...] = (0.0, 10.0, 20.0, 35.0, 50.0, 75.0, 100.0)
DEFAULT_SPEED_BREAKPOINTS_RAD_S: tuple[float, ...] = (
    0.0,
    60.0,
    84.0,
    150.0,
    250.0,
    350.0,
    450.0,
    550.0,
    650.0,
)
DEFAULT_TORQUE_MAP_NM: tuple[tuple[float, ...], ...] = (
    (0.0, -5.0, -8.0, -12.0, -20.0, -30.0, -40.0, -55.0, -73.0),
    (20.0, 25.0, 25.0, 15.0, 0.0, -15.0, -30.0, -50.0, -73.0),
    (45.0, 55.0, 60.0, 50.0, 30.0, 5.0, -20.0, -45.0, -73.0),
    (80.0, 95.0, 105.0, 100.0, 80.0, 45.0, 5.0, -30.0, -73.0),
    (100.0, 130.0, 150.0, 160.0, 150.0, 120.0, 70.0, 20.0, -73.0),
    (115.0, 160.0, 200.0, 240.0, 260.0, 250.0, 210.0, 140.0, -30.0),
    (120.0, 180.0, 220.0, 290.0, 320.0, 320.0, 300.0, 260.0, 0.0),
)


_ECU_RANGES = {
    "dt_s": (0.001, 0.1),
    "torque_min_nm": (-1000.0, 0.0),
    "torque_max_nm": (10.0, 5000.0),  # a small car engine to a heavy truck's
    "torque_rate_max_nm": (0.1, 5000.0),  # per step
    "torque_lag_s": (0.0, 1.0),  # 0 = no lag
    "initial_torque_nm": (-1000.0, 5000.0),
    "pedal_breakpoints_pct": (0.0, 100.0),  # every entry
    "speed_breakpoints_rad_s": (0.0, 1500.0),  # every entry
    "torque_map_nm": (-1000.0, 5000.0),  # every entry
    "idle_speed_rad_s": (30.0, 200.0),  # 290 to 1900 rpm
    "anti_stall_speed_rad_s": (0.0, 200.0),
    "idle_torque_ff_nm": (-500.0, 500.0),
    "idle_kp_nm_s_rad": (0.0, 100.0),
    "idle_ki_nm_rad": (0.0, 1000.0),
    "idle_integrator_max_nm": (0.0, 5000.0),
    "idle_leak_s": (0.0, 100.0),
    "rev_soft_start_rad_s": (0.0, 2000.0),
    "rev_limit_rad_s": (0.0, 2000.0),
    "rev_cut_rad_s": (0.0, 2000.0),
    "rev_cut_hysteresis_rad_s": (0.0, 500.0),
    "rev_torque_rate_min_nm_s": (1.0, 100_000.0),
    "rev_torque_rate_max_nm_s": (1.0, 100_000.0),
    "rev_accel_filter": (0.001, 1.0),
    "rev_free_inertia_kg_m2": (0.0, 100.0),
}


@with_ranges(_ECU_RANGES)
@dataclass(frozen=True)
class EcuParams:
    """Engine ECU firmware parameters.

    Torque path per 10 ms step: demand (driver map, TCU request arbitration) -> idle/anti-stall
    floor -> limits [``torque_min_nm``, ``torque_max_nm``] (the paper's (10): -73..320 Nm) ->
    build-up: T += clip((T_cmd - T)(1 - exp(-dt/lag)), -rate, +rate) with ``rate`` =
    ``torque_rate_max_nm`` per step (the paper's (12): 20 Nm per step).

    Idle/anti-stall floor: u = ``idle_torque_ff_nm`` + kp (w_target - w_e) + I. Without a TCU
    request (or with LIMIT) w_target = ``idle_speed_rad_s`` and the floor acts at every speed
    (it only binds near and below idle). With OVERRIDE w_target = ``anti_stall_speed_rad_s`` and
    the floor acts only below that speed, so it never fights the TCU's MPC above it.
    The integrator runs only while the floor binds and otherwise decays with ``idle_leak_s``.

    Rev limiter (`firmware_sim.ecu.firmware.rev_limit`), on every command, the TCU's included:
    a soft torque ceiling, armed from ``rev_soft_start_rad_s``, that falls at a bounded rate so
    that the speed ends at ``rev_limit_rad_s``: with the engine accelerating at a, a torque T
    taken away at rate R stops the rise after a T / (2 R) more, whatever the inertia behind
    the engine (J a = T less the load), so the ceiling falls at R = a T / (2 (w_lim - w))
    once that reaches ``rev_torque_rate_min_nm_s`` (at most ``rev_torque_rate_max_nm_s``) and
    rises back at the minimum rate when the speed no longer needs it; a is the crank speed's
    change per step, filtered with ``rev_accel_filter``. An engine whose torque over its
    acceleration is below ``rev_free_inertia_kg_m2`` drives no car (the clutch is open): its
    ceiling falls at R unbounded. The rate bounds the jerk on a locked
    driveline (R_w / (r1 rd J) R: 550 Nm/s is about 16 m/s^3 in first gear at 1160 kg, 300
    Nm/s about 7). The fuel cut is the backstop: at ``rev_cut_rad_s`` the command is the
    closed-throttle torque (pedal 0 % of the map) until the speed is
    ``rev_cut_hysteresis_rad_s`` below it again.
    """

    dt_s: float = STEP_S
    torque_min_nm: float = -73.0
    torque_max_nm: float = 320.0
    torque_rate_max_nm: float = 20.0
    torque_lag_s: float = 0.02
    initial_torque_nm: float = 2.5
    pedal_breakpoints_pct: tuple[float, ...] = DEFAULT_PEDAL_BREAKPOINTS_PCT
    speed_breakpoints_rad_s: tuple[float, ...] = DEFAULT_SPEED_BREAKPOINTS_RAD_S
    torque_map_nm: tuple[tuple[float, ...], ...] = DEFAULT_TORQUE_MAP_NM
    idle_speed_rad_s: float = 83.8
    anti_stall_speed_rad_s: float = 70.0
    idle_torque_ff_nm: float = 2.5
    idle_kp_nm_s_rad: float = 3.0
    idle_ki_nm_rad: float = 15.0
    """Integral gain [Nm per (rad/s) per s]."""
    idle_integrator_max_nm: float = 150.0
    idle_leak_s: float = 0.5
    rev_soft_start_rad_s: float = 460.0
    rev_limit_rad_s: float = 590.0
    rev_cut_rad_s: float = 600.0
    rev_cut_hysteresis_rad_s: float = 20.0
    rev_torque_rate_min_nm_s: float = 300.0
    rev_torque_rate_max_nm_s: float = 550.0
    rev_accel_filter: float = 0.2
    rev_free_inertia_kg_m2: float = 0.4

    def __post_init__(self) -> None:
        require_ranges(self)
        require_fields_finite(self)
        require_positive("EcuParams.dt_s", self.dt_s)
        require(
            self.torque_max_nm > self.torque_min_nm,
            "EcuParams.torque_max_nm",
            self.torque_max_nm,
            f"be > torque_min_nm={self.torque_min_nm}",
        )
        require_positive("EcuParams.torque_rate_max_nm", self.torque_rate_max_nm)
        require(
            self.rev_torque_rate_min_nm_s <= self.rev_torque_rate_max_nm_s,
            "EcuParams.rev_torque_rate_max_nm_s",
            self.rev_torque_rate_max_nm_s,
            f"be >= rev_torque_rate_min_nm_s={self.rev_torque_rate_min_nm_s}",
        )
        require(
            self.rev_soft_start_rad_s <= self.rev_limit_rad_s <= self.rev_cut_rad_s,
            "EcuParams.rev_limit_rad_s",
            self.rev_limit_rad_s,
            f"lie in [rev_soft_start_rad_s, rev_cut_rad_s] = [{self.rev_soft_start_rad_s}, "
            f"{self.rev_cut_rad_s}]",
        )
        require_non_negative("EcuParams.torque_lag_s", self.torque_lag_s)  # 0 = no lag
        require(
            self.torque_min_nm <= self.initial_torque_nm <= self.torque_max_nm,
            "EcuParams.initial_torque_nm",
            self.initial_torque_nm,
            "lie within the torque limits",
        )
        for name in ("pedal_breakpoints_pct", "speed_breakpoints_rad_s"):
            bp = getattr(self, name)
            require(
                len(bp) >= 2 and all(b > a for a, b in pairwise(bp)),
                f"EcuParams.{name}",
                bp,
                "have >= 2 strictly increasing breakpoints",
            )
        require(
            len(self.torque_map_nm) == len(self.pedal_breakpoints_pct),
            "EcuParams.torque_map_nm",
            self.torque_map_nm,
            "have one row per pedal breakpoint",
        )
        for k, row in enumerate(self.torque_map_nm):
            require(
                len(row) == len(self.speed_breakpoints_rad_s),
                f"EcuParams.torque_map_nm[{k}]",
                row,
                "have one value per speed breakpoint",
            )
            require(
                all(math.isfinite(v) for v in row),
                f"EcuParams.torque_map_nm[{k}]",
                row,
                "be finite",
            )
        require(
            0.0 < self.anti_stall_speed_rad_s <= self.idle_speed_rad_s,
            "EcuParams.anti_stall_speed_rad_s",
            self.anti_stall_speed_rad_s,
            f"lie in (0, idle_speed_rad_s={self.idle_speed_rad_s}]",
        )
        for name in ("idle_kp_nm_s_rad", "idle_ki_nm_rad", "idle_integrator_max_nm", "idle_leak_s"):
            require_non_negative(f"EcuParams.{name}", getattr(self, name))
