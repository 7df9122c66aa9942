"""ECU parameters and the torque-request mode. Pure data, no CAN."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from enum import IntEnum
from itertools import pairwise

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


class TorqueRequestMode(IntEnum):
    """How the ECU treats the TCU's torque request."""

    NONE = 0  # no request: the driver's demand
    OVERRIDE = 1  # the request replaces the driver's demand
    LIMIT = 2  # the request is a maximum: min(driver demand, request)


def _check(ok: bool, name: str, value: object, rule: str) -> None:
    if not ok:
        text = rule if rule.startswith("must") else "must be " + rule
        raise ValueError(f"EcuParams.{name}={value!r}: {text}")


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
    """

    dt_s: float = 0.01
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

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, float):
                _check(math.isfinite(v), f.name, v, "must be finite")
        _check(self.dt_s > 0.0, "dt_s", self.dt_s, "> 0")
        _check(
            self.torque_max_nm > self.torque_min_nm,
            "torque_max_nm",
            self.torque_max_nm,
            f"> torque_min_nm={self.torque_min_nm}",
        )
        _check(self.torque_rate_max_nm > 0.0, "torque_rate_max_nm", self.torque_rate_max_nm, "> 0")
        _check(self.torque_lag_s >= 0.0, "torque_lag_s", self.torque_lag_s, ">= 0 (0 = no lag)")
        _check(
            self.torque_min_nm <= self.initial_torque_nm <= self.torque_max_nm,
            "initial_torque_nm",
            self.initial_torque_nm,
            "must lie within the torque limits",
        )
        for name in ("pedal_breakpoints_pct", "speed_breakpoints_rad_s"):
            bp = getattr(self, name)
            _check(
                len(bp) >= 2 and all(b > a for a, b in pairwise(bp)),
                name,
                bp,
                "needs >= 2 strictly increasing breakpoints",
            )
        _check(
            len(self.torque_map_nm) == len(self.pedal_breakpoints_pct),
            "torque_map_nm",
            self.torque_map_nm,
            "needs one row per pedal breakpoint",
        )
        for k, row in enumerate(self.torque_map_nm):
            _check(
                len(row) == len(self.speed_breakpoints_rad_s),
                f"torque_map_nm[{k}]",
                row,
                "needs one value per speed breakpoint",
            )
            _check(all(math.isfinite(v) for v in row), f"torque_map_nm[{k}]", row, "must be finite")
        _check(
            0.0 < self.anti_stall_speed_rad_s <= self.idle_speed_rad_s,
            "anti_stall_speed_rad_s",
            self.anti_stall_speed_rad_s,
            f"in (0, idle_speed_rad_s={self.idle_speed_rad_s}]",
        )
        for name in ("idle_kp_nm_s_rad", "idle_ki_nm_rad", "idle_integrator_max_nm", "idle_leak_s"):
            _check(getattr(self, name) >= 0.0, name, getattr(self, name), ">= 0")
