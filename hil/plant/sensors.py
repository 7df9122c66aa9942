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


class SensorModel:
    """The readings of one `NoiseParams`: true value + std * standard normal, saturated to the
    range (``min(max(v, low), high)``, written out), its stds and ranges read once; the load
    torque with its offset besides."""

    __slots__ = ("_stds", "_crank", "_clutch", "_wheel", "_throwout", "_load_offset")

    def __init__(self, noise: NoiseParams) -> None:
        self._stds = noise.stds()
        self._load_offset = noise.load_torque_offset_nm
        self._crank = noise.crank_speed_range_rad_s
        self._clutch = noise.clutch_speed_range_rad_s
        self._wheel = noise.wheel_speed_range_rad_s
        self._throwout = noise.throwout_pos_range_mm

    def read(
        self,
        normals: list[float],
        crank_speed_rad_s: float,
        clutch_speed_rad_s: float,
        wheel_speed_rad_s: float,
        throwout_pos_mm: float,
        load_torque_nm: float,
        road_slope_rad: float,
    ) -> tuple[float, float, float, float, float, float]:
        """The six readings, in `SensorReadings`' order, from six standard ``normals``."""
        u0, u1, u2, u3, u4, u5 = normals
        s0, s1, s2, s3, s4, s5 = self._stds
        lo, hi = self._crank
        crank = crank_speed_rad_s + u0 * s0
        crank = lo if lo > crank else crank  # max(crank, lo)
        crank = hi if hi < crank else crank  # min(., hi)
        lo, hi = self._clutch
        clutch = clutch_speed_rad_s + u1 * s1
        clutch = lo if lo > clutch else clutch
        clutch = hi if hi < clutch else clutch
        lo, hi = self._wheel
        wheel = wheel_speed_rad_s + u2 * s2
        wheel = lo if lo > wheel else wheel
        wheel = hi if hi < wheel else wheel
        lo, hi = self._throwout
        throwout = throwout_pos_mm + u3 * s3
        throwout = lo if lo > throwout else throwout
        throwout = hi if hi < throwout else throwout
        load = load_torque_nm + self._load_offset + u4 * s4
        return crank, clutch, wheel, throwout, load, road_slope_rad + u5 * s5


class NormalDraws:
    """Six standard normals per reading from ``rng``, drawn in blocks of ``block`` readings.

    The same numbers, in the same order, as one ``rng.standard_normal(6)`` per reading (a
    `numpy.random.Generator` draws its normals one after the other whatever the size asked:
    a test checks it); one draw per block instead of per reading.
    """

    __slots__ = ("_rng", "_block", "_rows")

    def __init__(self, rng: np.random.Generator, block: int = 128) -> None:
        self._rng = rng
        self._block = block
        self._rows = iter(())

    def take(self) -> list[float]:
        try:
            return next(self._rows)
        except StopIteration:
            self._rows = iter(self._rng.standard_normal((self._block, 6)).tolist())
            return next(self._rows)
