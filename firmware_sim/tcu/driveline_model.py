"""Control-oriented driveline model of the slip phase: equations (4)-(7) and (9) of the paper.

States x = [w_e, w_w] (engine and wheel speed, rad/s), inputs u = [T_e, T_fc, T_w] (engine
torque, clutch torque, wheel load torque, Nm), outputs y = x. The continuous model is

    J_ef dw_e/dt = T_e - b_e w_e - T_fc                              (4)
    J_v  dw_w/dt = r1 rd T_fc - b_g (r1 rd)^2 w_w - T_w               (5)

and `discretize` turns it into the discrete model (9) by an exact zero-order hold.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from firmware_sim._checks import require_non_negative, require_positive
from firmware_sim.timebase import STEP_S

__all__ = [
    "GRAVITY_M_S2",
    "NOMINAL_VEHICLE_MASS_KG",
    "NOMINAL_WHEEL_RADIUS_M",
    "DrivelineParams",
    "continuous_matrices",
    "discretize",
]

GRAVITY_M_S2 = 9.81  # g of (8)
NOMINAL_VEHICLE_MASS_KG = 1450.0  # m of (7) and (8), the compact car of the nominal model
NOMINAL_WHEEL_RADIUS_M = 0.30  # R_w


@dataclass(frozen=True)
class DrivelineParams:
    """Parameters of the two-inertia slip-phase driveline (4)-(5).

    j_ef_kg_m2: engine + flywheel inertia J_ef = J_e + J_f (6).
    b_e_nm_s_rad: engine viscous damping b_e.
    j_v_kg_m2: vehicle-side inertia reduced to the wheels J_v (7); see `from_vehicle`.
    b_g_nm_s_rad: gearbox viscous damping b_g (acts on the clutch-disc speed).
    r1, rd: gear ratio (engine side) and differential ratio (dimensionless).
    """

    j_ef_kg_m2: float = 0.20
    b_e_nm_s_rad: float = 0.03
    j_v_kg_m2: float = 137.0897888
    b_g_nm_s_rad: float = 0.01
    r1: float = 3.8
    rd: float = 3.9

    def __post_init__(self) -> None:
        require_positive("j_ef_kg_m2", self.j_ef_kg_m2)
        require_non_negative("b_e_nm_s_rad", self.b_e_nm_s_rad)
        require_positive("j_v_kg_m2", self.j_v_kg_m2)
        require_non_negative("b_g_nm_s_rad", self.b_g_nm_s_rad)
        require_positive("r1", self.r1)
        require_positive("rd", self.rd)

    @property
    def total_ratio(self) -> float:
        """r1 rd: clutch-disc speed over wheel speed (w_c = r1 rd w_w)."""
        return self.r1 * self.rd

    @classmethod
    def from_vehicle(
        cls,
        *,
        vehicle_mass_kg: float = NOMINAL_VEHICLE_MASS_KG,
        wheel_radius_m: float = NOMINAL_WHEEL_RADIUS_M,
        j_wheels_kg_m2: float = 3.6,
        j_d_kg_m2: float = 0.05,
        j_g2_kg_m2: float = 0.02,
        j_g1_kg_m2: float = 0.002,
        j_c_kg_m2: float = 0.01,
        # the class's own defaults (the names are the fields' defaults in the class body)
        j_ef_kg_m2: float = j_ef_kg_m2,
        b_e_nm_s_rad: float = b_e_nm_s_rad,
        b_g_nm_s_rad: float = b_g_nm_s_rad,
        r1: float = r1,
        rd: float = rd,
    ) -> DrivelineParams:
        """Build the parameters from vehicle values, with J_v by (7).

        J_w = j_wheels + m R_w^2 (the vehicle's mass seen at the wheels; the paper's J_v has
        no separate mass term), J_v = J_w + J_d + J_g2 rd^2 + (J_g1 + J_c)(r1 rd)^2.
        With the defaults J_v is about 137.1 kg m^2.
        """
        require_positive("vehicle_mass_kg", vehicle_mass_kg)
        require_positive("wheel_radius_m", wheel_radius_m)
        for name, value in (
            ("j_wheels_kg_m2", j_wheels_kg_m2),
            ("j_d_kg_m2", j_d_kg_m2),
            ("j_g2_kg_m2", j_g2_kg_m2),
            ("j_g1_kg_m2", j_g1_kg_m2),
            ("j_c_kg_m2", j_c_kg_m2),
        ):
            require_non_negative(name, value)
        require_positive("r1", r1)
        require_positive("rd", rd)
        j_w = j_wheels_kg_m2 + vehicle_mass_kg * wheel_radius_m**2
        j_v = j_w + j_d_kg_m2 + j_g2_kg_m2 * rd**2 + (j_g1_kg_m2 + j_c_kg_m2) * (r1 * rd) ** 2
        return cls(
            j_ef_kg_m2=j_ef_kg_m2,
            b_e_nm_s_rad=b_e_nm_s_rad,
            j_v_kg_m2=j_v,
            b_g_nm_s_rad=b_g_nm_s_rad,
            r1=r1,
            rd=rd,
        )


def continuous_matrices(params: DrivelineParams) -> tuple[np.ndarray, np.ndarray]:
    """Continuous-time (A_c, B_c) of (4)-(5): dx/dt = A_c x + B_c [T_e, T_fc, T_w]."""
    r = params.total_ratio
    a_c = np.array(
        [
            [-params.b_e_nm_s_rad / params.j_ef_kg_m2, 0.0],
            [0.0, -params.b_g_nm_s_rad * r**2 / params.j_v_kg_m2],
        ]
    )
    b_c = np.array(
        [
            [1.0 / params.j_ef_kg_m2, -1.0 / params.j_ef_kg_m2, 0.0],
            [0.0, r / params.j_v_kg_m2, -1.0 / params.j_v_kg_m2],
        ]
    )
    return a_c, b_c


def discretize(params: DrivelineParams, dt_s: float = STEP_S) -> tuple[np.ndarray, np.ndarray]:
    """Discrete model (9) by exact zero-order hold of (4)-(5) at the sample time dt_s.

    Returns (A_d, B_d) with x[k+1] = A_d x[k] + B_d [T_e, T_fc, T_w][k]; A_d is 2x2, B_d is
    2x3 (columns: engine torque, clutch torque, load torque). C = I (y = x).
    """
    require_positive("dt_s", dt_s)
    a_c, b_c = continuous_matrices(params)
    # exp(dt [[A, B], [0, 0]]) = [[A_d, B_d], [0, I]]: the zero-order hold, computed as
    # scipy.signal.cont2discrete(..., method="zoh") does (same bits), without importing
    # scipy.signal (0.6 s of every node's start-up); scipy.linalg only here, where the TCU
    # builds its model: the ECU and plant processes never load it (0.2 s of their start-up)
    import scipy.linalg

    n, m = a_c.shape[0], b_c.shape[1]
    em = np.vstack((np.hstack((a_c, b_c)), np.hstack((np.zeros((m, n)), np.zeros((m, m))))))
    ms = scipy.linalg.expm(dt_s * em)[:n, :]
    return np.asarray(ms[:, :n], dtype=float), np.asarray(ms[:, n:], dtype=float)
