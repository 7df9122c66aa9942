"""Sensor model: true value + Gaussian noise from a seeded generator, saturated to the range."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from firmware_sim._frozen import quick_init
from hil.plant.params import NoiseParams


@quick_init
@dataclass(frozen=True)
class SensorReadings:
    crank_speed_rad_s: float
    clutch_speed_rad_s: float
    wheel_speed_rad_s: float
    throwout_pos_mm: float
    load_torque_nm: float
    road_slope_rad: float


def _sat(x: float, rng: tuple[float, float]) -> float:
    return min(max(x, rng[0]), rng[1])


def read_sensors(
    noise: NoiseParams,
    rng: np.random.Generator,
    *,
    crank_speed_rad_s: float,
    clutch_speed_rad_s: float,
    wheel_speed_rad_s: float,
    throwout_pos_mm: float,
    load_torque_nm: float,
    road_slope_rad: float,
) -> SensorReadings:
    """One reading of every sensor. Always draws six standard normals, in a fixed order."""
    z = [u * std for u, std in zip(rng.standard_normal(6).tolist(), noise.stds(), strict=True)]
    return SensorReadings(
        crank_speed_rad_s=_sat(crank_speed_rad_s + z[0], noise.crank_speed_range_rad_s),
        clutch_speed_rad_s=_sat(clutch_speed_rad_s + z[1], noise.clutch_speed_range_rad_s),
        wheel_speed_rad_s=_sat(wheel_speed_rad_s + z[2], noise.wheel_speed_range_rad_s),
        throwout_pos_mm=_sat(throwout_pos_mm + z[3], noise.throwout_pos_range_mm),
        load_torque_nm=load_torque_nm + z[4],
        road_slope_rad=road_slope_rad + z[5],
    )
