"""The vehicle's mass, estimated online from the drive: a scalar Kalman filter on the momentum
balance of the whole driveline, (4) and (5) added through the clutch torque.

(4) and (5) share the clutch torque T_fc; eliminating it (r = r1 rd),

    r (T_e - b_e w_e - J_ef dw_e/dt) - b_g r^2 w_w - T_w = J_v dw_w/dt,

holds slipping and locked alike (locked, w_e = r w_w and the same equation holds). Over a window
of N frames [t_a, t_b], integrated (no derivative of a noisy speed, only its end values), with
J_v = J_0 + m R_w^2 by (7) and the road load (8) as T_w = m g R_w (sin phi + f cos phi) +
c_aero w_w^2 while the car moves forward with the brake off:

    y = r (sum T_e dt - b_e int w_e - J_ef dw_e) - b_g r^2 int w_w - c_aero int w_w^2 - J_0 dw_w
      = m (R_w^2 dw_w + g R_w int (sin phi + f cos phi) dt) = m phi

(dw = w(t_b) - w(t_a), the integrals by the trapezoid rule over the frames, T_e the ECU's actual
torque over each frame). Every quantity is what the TCU receives: the ECU's torque and crank
speed, the wheel speed, the road slope, the brake pedal. The plant's load torque
(PLANT_Vehicle.LoadTorque) is not used: it is the road load itself, which a real TCU cannot
measure. Each window is one measurement y = m phi + v of the state m (random walk q per window),
v of standard deviation `window_noise_nm_s` (mostly the wheel-speed sensor's noise at the window's
ends: m R_w^2 sqrt(2) 0.03 rad/s is about 5.5 N m s); an innovation is clipped to
`innovation_gate` of its standard deviations (a window with a disturbance the model lacks, e.g.
a kerb, moves the estimate only so far, and a wrong estimate is never locked in by a gate). The
filter starts from the nominal mass with `prior_std_frac` of it and keeps what it learnt across
launches, so later launches start from a better model.

The hill hold (the standing car's load, `road_load_nm`) pre-loads the grade's torque alone: the
rolling resistance holds a standing car either way, so the hold fits masses within f / tan(phi)
of its own (15 % on 8 %, 10 % on 12 %). Before the first drive the estimate is the nominal mass
with 25 % of it as its standard deviation, and the hold leans to the heavier side, the estimate
plus `hold_std_factor` of them: a car heavier than the hold rolls back until the clutch catches
it, and the turnaround (the rolling resistance reversing with the motion, 2 f m g at once) is a
larger jerk than the lurch of a lighter car as the brake lets go (the brake's release rate over
the mass; measured, mass x1.3 on 12 % at the nominal hold: 15.6-17.2 m/s^3, at 0.35 sigma:
8.8-9.4; mass x0.8 on 8 %: 8.5-10.3 / 8.1-9.7; at 1 sigma x0.8 on 8 %: 10.8).

The MPC's model uses the estimate in steps of `model_step_frac` of the nominal mass
(`model_mass_kg`): switched when the estimate is confident (std below `model_confidence_frac`)
and further than `model_switch_frac` from the model in use (hysteresis: a noisy estimate does not
toggle the model). Shaped for a C port: scalars only, no exception on the step's values.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from firmware_sim._checks import require_field_types, require_ranges, with_ranges
from firmware_sim.tcu.driveline_model import GRAVITY_M_S2, DrivelineParams

__all__ = ["MassParams", "VehicleMassEstimator"]


@with_ranges(
    {
        "window_steps": (2, 1000),
        "moving_speed_rad_s": (0.0, 100.0),
        "prior_std_frac": (1e-3, 10.0),
        "window_noise_nm_s": (1e-6, 1e6),
        "random_walk_frac": (0.0, 1.0),
        "innovation_gate": (0.5, 1000.0),
        "mass_min_frac": (0.1, 1.0),
        "mass_max_frac": (1.0, 10.0),
        "model_step_frac": (0.001, 1.0),
        "model_switch_frac": (0.0, 1.0),
        "model_confidence_frac": (0.0, 10.0),
        "hold_std_factor": (0.0, 10.0),
        "aero_drag_area_m2": (0.0, 20.0),
        "air_density_kg_m3": (0.0, 2.0),
    }
)
@dataclass(frozen=True)
class MassParams:
    """The mass estimator (see the module doc).

    window_steps: frames per measurement window; moving_speed_rad_s: the wheel speed that every
    sample of a window must exceed (moving forward: the Coulomb parts of (8) have a known sign);
    prior_std_frac: the start's standard deviation, of the nominal mass; window_noise_nm_s: the
    noise of y per window [N m s at the wheels]; random_walk_frac: the mass's random walk per
    window, of the nominal mass; innovation_gate: innovations are clipped to this many of their
    standard deviations; mass_min_frac / mass_max_frac: the estimate's range, of
    the nominal mass; model_step_frac / model_switch_frac / model_confidence_frac: the MPC
    model's mass steps, the distance of the estimate from the model's mass that switches it, and
    the largest std (of the estimate) at which it does; hold_std_factor: the hill hold's mass is
    the estimate plus this many standard deviations; aero_drag_area_m2 (C_x A) and
    air_density_kg_m3: the nominal aerodynamic drag of (8).
    """

    window_steps: int = 10
    moving_speed_rad_s: float = 0.5
    prior_std_frac: float = 0.25
    window_noise_nm_s: float = 6.0
    random_walk_frac: float = 0.001
    innovation_gate: float = 3.0
    mass_min_frac: float = 0.5
    mass_max_frac: float = 2.0
    model_step_frac: float = 0.05
    model_switch_frac: float = 0.04
    model_confidence_frac: float = 0.05
    hold_std_factor: float = 0.35
    aero_drag_area_m2: float = 0.672
    air_density_kg_m3: float = 1.2

    def __post_init__(self) -> None:
        require_field_types(self)
        require_ranges(self)


class VehicleMassEstimator:
    """m of (7)-(8) from the drive (module doc): `step` every 10 ms, `mass_kg`, `std_kg`,
    `model_mass_kg`."""

    def __init__(
        self,
        params: MassParams,
        driveline: DrivelineParams,
        nominal_mass_kg: float,
        wheel_radius_m: float,
        rolling_coefficient: float,
        dt_s: float,
    ) -> None:
        self.params = p = params
        self._nominal = nominal_mass_kg
        self._r_w = wheel_radius_m
        self._f_roll = rolling_coefficient
        self._dt = dt_s
        self._ratio = driveline.total_ratio
        self._j_ef, self._b_e, self._b_g = (
            driveline.j_ef_kg_m2,
            driveline.b_e_nm_s_rad,
            driveline.b_g_nm_s_rad,
        )
        self._j_0 = driveline.j_v_kg_m2 - nominal_mass_kg * wheel_radius_m**2  # J_v without m R_w^2
        self._c_aero = 0.5 * p.air_density_kg_m3 * p.aero_drag_area_m2 * wheel_radius_m**3
        self._m = nominal_mass_kg
        self._var = (p.prior_std_frac * nominal_mass_kg) ** 2
        self._q = (p.random_walk_frac * nominal_mass_kg) ** 2
        self._r = p.window_noise_nm_s**2
        self._model = nominal_mass_kg
        self.windows = 0
        """Windows used since start."""
        self._open = False
        self._n = 0
        self._first = (0.0, 0.0)  # (w_e, w_w) at the window's start
        self._last = (0.0, 0.0, 0.0, 0.0)  # (T_e, w_e, w_w, load factor) of the last sample
        self._sums = [0.0, 0.0, 0.0, 0.0, 0.0]  # T_e dt, int w_e, int w_w, int w_w^2, int load

    @property
    def mass_kg(self) -> float:
        return self._m

    @property
    def std_kg(self) -> float:
        return math.sqrt(self._var)

    @property
    def lower_mass_kg(self) -> float:
        """The estimate less one standard deviation (at least mass_min_frac of the nominal): the
        lightest car the estimate allows, for what must not overshoot in a lighter one."""
        return max(self._m - self.std_kg, self.params.mass_min_frac * self._nominal)

    def road_load_nm(self, wheel_speed_rad_s: float, road_slope_rad: float) -> float:
        """T_w of (8) at the estimated mass with the brake off [Nm at the wheels]: grade,
        rolling resistance against the motion, aerodynamic drag; within +-moving_speed_rad_s
        the grade alone at the estimate plus hold_std_factor standard deviations (the hill
        hold: a standing wheel's rolling resistance holds either way). What the MPC takes as
        its measured disturbance (the plant's LoadTorque is not used: no TCU has that sensor)."""
        w, mass = wheel_speed_rad_s, self._m
        rolling = self._f_roll * math.cos(road_slope_rad)
        if abs(w) <= self.params.moving_speed_rad_s:  # standing: the hold (module doc)
            rolling = 0.0
            mass += self.params.hold_std_factor * self.std_kg
        elif w < 0.0:
            rolling = -rolling
        weight = mass * GRAVITY_M_S2 * self._r_w
        return weight * (math.sin(road_slope_rad) + rolling) + self._c_aero * w * abs(w)

    def torque_step_nm(self, jerk_m_s3: float) -> float:
        """The clutch-torque change per step that makes jerk_m_s3 at the vehicle while the
        clutch slips, jerk J_v dt / (R_w r1 rd), with J_v of the lightest car the estimate
        allows (`lower_mass_kg`: a lighter car than the estimate accelerates faster)."""
        j_v = self.inertia_kg_m2(self.lower_mass_kg)
        return jerk_m_s3 * j_v * self._dt / (self._r_w * self._ratio)

    def inertia_kg_m2(self, mass_kg: float) -> float:
        """J_v of (7) with the vehicle's mass mass_kg."""
        return self._j_0 + mass_kg * self._r_w * self._r_w

    @property
    def model_mass_kg(self) -> float:
        """The mass of the MPC's model: the estimate in steps of model_step_frac (module doc)."""
        return self._model

    def step(
        self,
        usable: bool,
        engine_torque_nm: float,
        engine_speed_rad_s: float,
        wheel_speed_rad_s: float,
        road_slope_rad: float,
    ) -> None:
        """One frame: usable when this step's ECU and plant frames are fresh, the brake is
        off and the car is in a drive state; engine_torque_nm acts over the frame that starts
        now (the ECU's actual torque), the speeds and slope are this step's samples."""
        values = (engine_torque_nm, engine_speed_rad_s, wheel_speed_rad_s, road_slope_rad)
        usable = (
            usable
            and all(math.isfinite(v) for v in values)
            and wheel_speed_rad_s > self.params.moving_speed_rad_s
        )
        if not usable:
            self._open = False
            return
        load = math.sin(road_slope_rad) + self._f_roll * math.cos(road_slope_rad)
        sample = (engine_torque_nm, engine_speed_rad_s, wheel_speed_rad_s, load)
        if not self._open:
            self._open, self._n = True, 0
            self._first = (engine_speed_rad_s, wheel_speed_rad_s)
            self._sums = [0.0, 0.0, 0.0, 0.0, 0.0]
        else:
            self._accumulate(sample)
        self._last = sample
        if self._n >= self.params.window_steps:
            self._update(engine_speed_rad_s, wheel_speed_rad_s)
            self._first = (engine_speed_rad_s, wheel_speed_rad_s)
            self._n = 0
            self._sums = [0.0, 0.0, 0.0, 0.0, 0.0]

    def _accumulate(self, sample: tuple[float, float, float, float]) -> None:
        """The frame from the last sample to this one (trapezoids; the last torque)."""
        te_0, we_0, ww_0, load_0 = self._last
        _, we_1, ww_1, load_1 = sample
        half = 0.5 * self._dt
        s = self._sums
        s[0] += te_0 * self._dt
        s[1] += half * (we_0 + we_1)
        s[2] += half * (ww_0 + ww_1)
        s[3] += half * (ww_0 * ww_0 + ww_1 * ww_1)
        s[4] += half * (load_0 + load_1)
        self._n += 1

    def _update(self, w_e: float, w_w: float) -> None:
        """The window's measurement y = m phi (module doc) into the filter."""
        te_dt, int_we, int_ww, int_ww2, int_load = self._sums
        d_we, d_ww = w_e - self._first[0], w_w - self._first[1]
        r = self._ratio
        y = (
            r * (te_dt - self._b_e * int_we - self._j_ef * d_we)
            - self._b_g * r * r * int_ww
            - self._c_aero * int_ww2
            - self._j_0 * d_ww
        )
        phi = self._r_w * self._r_w * d_ww + GRAVITY_M_S2 * self._r_w * int_load
        var = self._var + self._q
        s_var = phi * phi * var + self._r
        bound = self.params.innovation_gate * math.sqrt(s_var)
        innovation = min(max(y - phi * self._m, -bound), bound)
        gain = var * phi / s_var
        p = self.params
        m = self._m + gain * innovation
        self._m = min(max(m, p.mass_min_frac * self._nominal), p.mass_max_frac * self._nominal)
        self._var = (1.0 - gain * phi) * var
        self.windows += 1
        self._switch_model()

    def _switch_model(self) -> None:
        p = self.params
        if self.std_kg > p.model_confidence_frac * self._m:
            return
        if abs(self._m - self._model) <= p.model_switch_frac * self._nominal:
            return
        step = p.model_step_frac * self._nominal
        self._model = self._nominal + step * round((self._m - self._nominal) / step)
