"""Wheel-speed observer: a Kalman filter on the vehicle side (5) of the driveline.

The MPC starts from the measured wheel speed w_w, and the wheel-speed sensor's noise (0.03
rad/s on the rig, 0.44 rad/s at the clutch disc) goes straight into the MPC's moves - through
the engine torque also into the lock-up, where a locked clutch passes every engine-torque move
to the vehicle. The vehicle side is well known, though: (5),

    J_v dw_w/dt = r1 rd T_fc - b_g (r1 rd)^2 w_w - T_w,

with the clutch torque from the estimator (16b) (the mean over the frame that just ended) and
the load T_w measured, and a large J_v makes w_w change slowly. So w_w is predicted by (5) over
each frame and corrected by two sensors: the wheel speed and the clutch-disc speed over the
ratio (the disc sits on the gearbox input shaft, w_c = r1 rd w_w in gear, slipping or not; the
two sensors are independent). A random-walk torque d on the wheels (state 2) takes up what (5) leaves out.

A standing wheel is held by the Coulomb parts of (8) (brake, rolling resistance) which (5) does
not have; while the measured wheel speed is within the standstill band the filter follows the
measurement (and forgets its disturbance), so it starts from the standing car when it moves
off. Shaped for a C port: no exception on the step's values; a non-finite input resets the
filter to the measurement.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from firmware_sim._checks import (
    is_finite_number,
    require_positive,
    require_ranges,
    with_ranges,
)
from firmware_sim.tcu.driveline_model import DrivelineParams
from firmware_sim.tcu.kalman_update import (
    fuse_first_state_values,
    propagate_values,
    upper_rows,
)

__all__ = ["WheelObserverParams", "WheelSpeedObserver"]


@with_ranges(
    {
        "wheel_speed_noise_std_rad_s": (1e-6, 10.0),
        "clutch_speed_noise_std_rad_s": (1e-6, 100.0),
        "speed_process_std_rad_s": (0.0, 10.0),
        "disturbance_rw_std_nm": (0.0, 10_000.0),
    }
)
@dataclass(frozen=True)
class WheelObserverParams:
    """Noise figures of the wheel-speed observer.

    wheel_speed_noise_std_rad_s, clutch_speed_noise_std_rad_s: the two speed sensors (the
        defaults match the rig's, hil.plant NoiseParams).
    speed_process_std_rad_s: model error of (5) per frame on w_w.
    disturbance_rw_std_nm: change per frame of the unknown wheel torque d.
    """

    wheel_speed_noise_std_rad_s: float = 0.03
    clutch_speed_noise_std_rad_s: float = 0.3
    speed_process_std_rad_s: float = 0.002
    disturbance_rw_std_nm: float = 5.0

    def __post_init__(self) -> None:
        require_ranges(self)


class WheelSpeedObserver:
    """`update(wheel, clutch, T_fc, T_w) -> w_w` once per step (see the module doc); a
    measured |w_w| below standstill_rad_s is a standing wheel.

    T_fc is the clutch torque over the frame that ends at this sample, T_w the load measured
    at the last sample (held over the frame).
    """

    def __init__(
        self,
        params: WheelObserverParams,
        driveline: DrivelineParams,
        dt_s: float,
        standstill_rad_s: float,
    ) -> None:
        require_positive("dt_s", dt_s)
        self.params = params
        self._standstill = standstill_rad_s
        j_v, r = driveline.j_v_kg_m2, driveline.total_ratio
        k = driveline.b_g_nm_s_rad * r * r / j_v
        a = math.exp(-k * dt_s)
        g = dt_s / j_v if k == 0.0 else (1.0 - a) / (k * j_v)
        self._a = np.array([[a, -g], [0.0, 1.0]])  # d opposes like a load
        self._a_rows = upper_rows(self._a)
        self._g = g
        self._ratio = r
        self._q = np.diag([params.speed_process_std_rad_s**2, params.disturbance_rw_std_nm**2])
        self._q_rows = self._q.tolist()
        self._r_wheel = params.wheel_speed_noise_std_rad_s**2
        self._r_clutch = (params.clutch_speed_noise_std_rad_s / r) ** 2
        self._x: list[float] | None = None  # [w_w, d]
        self._p = [[0.0, 0.0], [0.0, 0.0]]
        self._load_nm = math.nan

    def reset(self) -> None:
        self._x = None
        self._load_nm = math.nan

    def _restart(self, wheel: float) -> float:
        self._x = [wheel, 0.0]
        self._p = [[self._r_wheel, 0.0], [0.0, self.params.disturbance_rw_std_nm**2]]
        return wheel

    def update(
        self,
        wheel_rad_s: float,
        clutch_rad_s: float,
        clutch_torque_nm: float,
        load_torque_nm: float,
    ) -> float:
        """The filtered wheel speed at this sample [rad/s] (the measurement itself while the
        wheel stands, before the first sample, or with a non-finite input)."""
        load, self._load_nm = self._load_nm, load_torque_nm
        if not is_finite_number(wheel_rad_s):
            self.reset()
            return math.nan
        if (
            self._x is None
            or abs(wheel_rad_s) < self._standstill
            or not (is_finite_number(clutch_torque_nm) and is_finite_number(load))
        ):
            return self._restart(wheel_rad_s)
        x, p = self._propagate(clutch_torque_nm, load)
        xs, rows = fuse_first_state_values(x, p, wheel_rad_s, self._r_wheel)
        if is_finite_number(clutch_rad_s):
            xs, rows = fuse_first_state_values(xs, rows, clutch_rad_s / self._ratio, self._r_clutch)
        self._x, self._p = xs, rows
        return xs[0]

    def _propagate(self, clutch_torque_nm: float, load: float) -> tuple[list, list]:
        """(5) over one frame: x = A x + g (r1 rd T_fc - T_w) on w_w, P = A P A^T + Q."""
        assert self._x is not None  # `step` restarts without a state
        x, p = propagate_values(self._a_rows, self._x, self._p, self._q_rows)
        x[0] += self._g * (self._ratio * clutch_torque_nm - load)
        return x, p

    def set_speed_noise(self, wheel_std_rad_s: float, clutch_std_rad_s: float) -> None:
        """The two speed sensors' noise to fuse at from now on (measured online,
        `firmware_sim.tcu.noise`; the parameters' values until then)."""
        if math.isfinite(wheel_std_rad_s) and wheel_std_rad_s > 0.0:
            self._r_wheel = wheel_std_rad_s * wheel_std_rad_s
        if math.isfinite(clutch_std_rad_s) and clutch_std_rad_s > 0.0:
            self._r_clutch = (clutch_std_rad_s / self._ratio) ** 2

    def predict(self, clutch_torque_nm: float, load_torque_nm: float) -> float:
        """The wheel speed at this sample without a new speed measurement (a lost frame):
        the model (5) over the frame, nothing fused (NaN before the first sample; the last
        value while the wheel stands)."""
        load, self._load_nm = self._load_nm, load_torque_nm
        if self._x is None:
            return math.nan
        standing = abs(self._x[0]) < self._standstill
        if standing or not (is_finite_number(clutch_torque_nm) and is_finite_number(load)):
            return self._x[0]
        self._x, self._p = self._propagate(clutch_torque_nm, load)
        return self._x[0]

    @property
    def ratio(self) -> float:
        """The total ratio: the clutch speed of a wheel speed."""
        return self._ratio
