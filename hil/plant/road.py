"""Road load at the wheels, paper eq. (8).

T_w = m g R_w (sin(phi) + f cos(phi)) + 1/2 rho A C_x v^2 R_w + T_brake              (8)

(8) is written for forward motion. The plant splits it into an *active* part, the grade torque
m g R_w sin(phi), which acts whatever the motion, and *resistive* parts that oppose the motion:
rolling resistance m g R_w f cos(phi) and the brake torque are Coulomb-like (at standstill they
hold the wheel up to their sum: stiction), aerodynamic drag is 1/2 rho A C_x v|v| R_w.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

from hil.plant.params import RoadParams, VehicleParams


@dataclass(frozen=True)
class RoadLoad:
    """The parts of T_w [Nm] at the current slope, brake and speed."""

    grade_nm: float
    """m g R_w sin(phi): positive uphill, acts against forward motion and at standstill."""
    rolling_nm: float
    """m g R_w f cos(phi) >= 0: magnitude, opposes the motion."""
    brake_nm: float
    """T_brake >= 0: magnitude, opposes the motion."""
    aero_coefficient_nm_s2: float
    """1/2 rho A C_x R_w^3: aerodynamic torque = coefficient * w_w |w_w|."""

    @cached_property
    def resistive_nm(self) -> float:
        """Coulomb part (rolling + brake): also the largest torque that holds a standing wheel."""
        return self.rolling_nm + self.brake_nm

    def aero_nm(self, wheel_speed_rad_s: float) -> float:
        return self.aero_coefficient_nm_s2 * wheel_speed_rad_s * abs(wheel_speed_rad_s)

    def total_nm(self, wheel_speed_rad_s: float) -> float:
        """T_w of (8); for w_w >= 0 exactly the paper's expression, mirrored for w_w < 0."""
        sign = -1.0 if wheel_speed_rad_s < 0.0 else 1.0
        return self.grade_nm + sign * self.resistive_nm + self.aero_nm(wheel_speed_rad_s)


def road_load(vehicle: VehicleParams, road: RoadParams, brake_pedal_pct: float) -> RoadLoad:
    """Evaluate the parts of (8) for a brake pedal position in [0, 100] %."""
    if not 0.0 <= brake_pedal_pct <= 100.0:
        raise ValueError(f"brake_pedal_pct={brake_pedal_pct!r}: must be in [0, 100]")
    phi = road.slope_rad
    weight_torque = vehicle.mass_kg * road.gravity_m_s2 * vehicle.wheel_radius_m
    return RoadLoad(
        grade_nm=weight_torque * math.sin(phi),
        rolling_nm=weight_torque * road.rolling_coefficient * math.cos(phi),
        brake_nm=vehicle.brake_torque_max_nm * brake_pedal_pct / 100.0,
        aero_coefficient_nm_s2=0.5
        * road.air_density_kg_m3
        * vehicle.frontal_area_m2
        * vehicle.drag_coefficient
        * vehicle.wheel_radius_m**3,
    )
