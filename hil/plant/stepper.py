"""The plant's 1 ms driveline step for its three common modes, on plain floats.

`integrate_step` (hil.plant.driveline) is the one definition of a step: the mode selection, the
implicit-midpoint update, the zero crossings and the energy booking. Most steps of a run are
in one of three modes and cross nothing: the wheel held with the clutch slipping (waiting at
the start), both turning with the clutch slipping (the launch) and the clutch locked with the
wheel turning (driving). For these `DrivelineStepper` does the very floating-point operations
of `integrate_step`, in the same order, with the parameter-derived constants computed once
(so its results are bit for bit those of `integrate_step`); for every other case (a speed at
its boundary or crossing zero, a mode change, the locked-and-held stall) it returns None and
the caller takes `integrate_step`. Nothing is booked before it decides, so the caller's fall
back starts from the same state. A test compares both on random states and loads.
"""

from __future__ import annotations

from hil.plant.driveline import DrivelineConstants, EnergyLedger
from hil.plant.road import RoadLoad

_ONE_TOL = 1.0 + 1e-12  # the mode check's tolerance of `_valid`, (1 + tol) and tol
_TOL = 1e-12


class DrivelineStepper:
    """The common-mode steps of `integrate_step` at the fixed step ``h`` into ``ledger``.

    ``use_road(road)`` sets the road load of the next steps (the caller does it whenever it
    changes). Each step method returns (w_e, w_w, T_fc) after the step, the mode unchanged, no
    lock-up or break-away, one piece; or None when `integrate_step` must take the step.
    """

    __slots__ = (
        "h",
        "r",
        "j_e",
        "b_e",
        "b_v",
        "neg_b_v",
        "half_b_e",
        "half_b_v",
        "den_e",
        "j_v",
        "den_v",
        "j_locked",
        "half_b_locked",
        "den_locked",
        "ledger",
        "road",
        "grade",
        "aero_c",
        "resistive",
        "resistive_limit",
        "rolling",
        "brake",
    )

    def __init__(self, c: DrivelineConstants, h: float, ledger: EnergyLedger) -> None:
        self.h = h
        self.r = c.ratio
        self.j_e, self.b_e, self.j_v, self.b_v = c.j_e, c.b_e, c.j_v, c.b_v
        self.neg_b_v = -c.b_v
        # the sub-expressions of `_advance` at tau = h, as it evaluates them (left to right)
        self.half_b_e = 0.5 * c.b_e
        self.half_b_v = 0.5 * c.b_v
        self.den_e = c.j_e + 0.5 * h * c.b_e
        self.den_v = c.j_v + 0.5 * h * c.b_v
        self.j_locked = c.j_locked
        self.half_b_locked = 0.5 * c.b_locked
        self.den_locked = c.j_locked + 0.5 * h * c.b_locked
        self.ledger = ledger
        self.road: RoadLoad | None = None

    def use_road(self, road: RoadLoad) -> None:
        self.road = road
        self.grade = road.grade_nm
        self.aero_c = road.aero_coefficient_nm_s2
        self.resistive = road.resistive_nm
        self.resistive_limit = road.resistive_nm * _ONE_TOL + _TOL
        self.rolling = road.rolling_nm
        self.brake = road.brake_nm

    def held(self, we: float, ww: float, slip: float, te: float, slip_nm: float):
        """Wheel held (``ww`` == 0), clutch slipping at ``slip`` = w_e - r w_w: the mode of
        `_select` is the held one if its stiction suffices (else None)."""
        if slip == 0.0:
            return None
        s = 1.0 if slip > 0.0 else -1.0
        r = self.r
        tc = s * slip_nm
        fw0 = self.neg_b_v * ww - self.grade - self.aero_c * ww * abs(ww)
        if abs(r * tc + fw0) > self.resistive_limit:
            return None
        h = self.h
        we1 = (self.j_e * we + h * ((te - tc) - self.half_b_e * we)) / self.den_e
        if s * (we1 - r * 0.0) <= 0.0:  # the slip may cross zero
            return None
        led = self.ledger
        wem = 0.5 * (we + we1)
        wwm = 0.5 * (ww + 0.0)
        led.engine_work_j += te * wem * h
        led.engine_damping_j += self.b_e * wem * wem * h
        led.driveline_damping_j += self.b_v * wwm * wwm * h
        led.clutch_slip_j += tc * (wem - r * wwm) * h
        return we1, 0.0, tc

    def locked(self, we: float, ww: float, te: float, capacity_nm: float):
        """Clutch locked (w_e == r w_w), wheel turning: it stays locked if the torque it must
        carry is within ``capacity_nm`` (else None)."""
        if ww == 0.0:
            return None
        d = 1.0 if ww > 0.0 else -1.0
        r = self.r
        aero = self.aero_c * ww * abs(ww)
        fe0 = te - self.b_e * we
        fw0 = self.neg_b_v * ww - self.grade - aero
        ae = r * ((r * fe0 + fw0 - d * self.resistive) / self.j_locked)
        tc = fe0 - self.j_e * ae
        if abs(tc) > capacity_nm * _ONE_TOL + _TOL:
            return None
        h = self.h
        f = r * te - self.grade - aero - d * self.resistive
        ww1 = (self.j_locked * ww + h * (f - self.half_b_locked * ww)) / self.den_locked
        if d * ww1 <= 0.0:  # the wheel may stop
            return None
        we1 = r * ww1
        led = self.ledger
        wem = 0.5 * (we + we1)
        wwm = 0.5 * (ww + ww1)
        led.engine_work_j += te * wem * h
        led.engine_damping_j += self.b_e * wem * wem * h
        led.driveline_damping_j += self.b_v * wwm * wwm * h
        led.grade_j += self.grade * wwm * h
        led.rolling_j += d * self.rolling * wwm * h
        led.brake_j += d * self.brake * wwm * h
        led.aero_j += aero * wwm * h
        return we1, ww1, tc

    def slipping(self, we: float, ww: float, slip: float, te: float, slip_nm: float):
        """Clutch slipping at ``slip`` = w_e - r w_w, wheel turning (None if either is zero or
        may cross zero within the step)."""
        if slip == 0.0 or ww == 0.0:
            return None
        s = 1.0 if slip > 0.0 else -1.0
        d = 1.0 if ww > 0.0 else -1.0
        r, h = self.r, self.h
        tc = s * slip_nm
        aero = self.aero_c * ww * abs(ww)
        we1 = (self.j_e * we + h * ((te - tc) - self.half_b_e * we)) / self.den_e
        fw = r * tc - self.grade - aero - d * self.resistive
        ww1 = (self.j_v * ww + h * (fw - self.half_b_v * ww)) / self.den_v
        if s * (we1 - r * ww1) <= 0.0 or d * ww1 <= 0.0:  # a speed may cross zero
            return None
        led = self.ledger
        wem = 0.5 * (we + we1)
        wwm = 0.5 * (ww + ww1)
        led.engine_work_j += te * wem * h
        led.engine_damping_j += self.b_e * wem * wem * h
        led.driveline_damping_j += self.b_v * wwm * wwm * h
        led.clutch_slip_j += tc * (wem - r * wwm) * h
        led.grade_j += self.grade * wwm * h
        led.rolling_j += d * self.rolling * wwm * h
        led.brake_j += d * self.brake * wwm * h
        led.aero_j += aero * wwm * h
        return we1, ww1, tc
