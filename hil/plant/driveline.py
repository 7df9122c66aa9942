"""Driveline dynamics, paper eqs. (4)-(8), with clutch lock-up/break-away and wheel stiction.

Slipping (two degrees of freedom, w_c = r1 rd w_w):
    J_ef dw_e/dt = T_e - b_e w_e - T_fc                                (4)
    J_v  dw_w/dt = r1 rd T_fc - b_g (r1 rd)^2 w_w - T_w                (5)
with T_fc = s |T_fc| opposing the slip (s = sign of w_e - w_c).

Locked (one degree of freedom, w_e = r1 rd w_w): adding (4) times r = r1 rd to (5),
    (J_ef r^2 + J_v) dw_w/dt = r T_e - (b_e r^2 + b_g r^2) w_w - T_w,
and the torque the clutch must carry to stay locked is T_fc = T_e - b_e w_e - J_ef dw_e/dt.

Mode logic (Karnopp-style, so there is no chattering):
- The clutch locks when the slip speed reaches zero within a step *and* the torque needed to
  stay locked is within the capacity n R mu F_fc(x_to); otherwise the slip reverses.
- It stays locked while the needed torque is within the capacity and breaks away, in the
  direction of the needed torque, when it is not.
- The wheel is held at zero speed (stiction) while the torque that would move it does not
  exceed rolling resistance + brake torque (the Coulomb parts of (8)); so a braked car at rest
  never creeps, and a car on a grade only rolls back when the grade wins.

Integration: within a step all torques are frozen (zero-order hold, aerodynamic torque from the
speed at the start of the piece) and the linear speed equations are advanced with the implicit
midpoint rule, J (w1 - w0) / h = F - b (w0 + w1) / 2, which is exact for the energy: with
w_mid = (w0 + w1) / 2, J (w1^2 - w0^2) / 2 = h (F w_mid - b w_mid^2). Every power term is
accumulated with the same w_mid, so the energy balance closes to rounding error. A step is split
at the instant a slip or wheel speed crosses zero (found by regula falsi on the same update);
the speeds are then put exactly on the constraint (momentum-conserving for the clutch, the
tiny kinetic-energy difference booked to the clutch or to the wheel resistances).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import NamedTuple

from firmware_sim._frozen import quick_init
from hil.plant.params import EngineParams, VehicleParams
from hil.plant.road import RoadLoad

_MAX_PIECES = 8
_ROOT_ITERATIONS = 30


@dataclass(frozen=True)
class DrivelineConstants:
    """Inertias [kg m^2], viscous coefficients [N m s/rad] and the ratio r = r1 rd."""

    j_e: float
    b_e: float
    j_v: float
    b_v: float
    ratio: float

    @classmethod
    def from_params(cls, vehicle: VehicleParams, engine: EngineParams) -> DrivelineConstants:
        return cls(
            j_e=engine.inertia_kg_m2,
            b_e=engine.damping_nm_s_rad,
            j_v=vehicle.j_v_kg_m2,
            b_v=vehicle.b_v_nm_s_rad,
            ratio=vehicle.total_ratio,
        )

    @cached_property
    def j_locked(self) -> float:
        """Inertia of the locked driveline reduced to the wheels, J_ef r^2 + J_v."""
        return self.j_e * self.ratio**2 + self.j_v

    @cached_property
    def b_locked(self) -> float:
        """Viscous coefficient of the locked driveline reduced to the wheels."""
        return self.b_e * self.ratio**2 + self.b_v


@quick_init
@dataclass(frozen=True)
class DrivelineState:
    """Speeds [rad/s] and the stick/slip flags.

    ``locked``: the clutch is locked (then w_e == r w_w exactly). ``wheel_held``: the wheel is
    held at standstill by stiction (then w_w == 0 exactly).
    """

    engine_speed_rad_s: float
    wheel_speed_rad_s: float
    locked: bool = False
    wheel_held: bool = False

    def slip_rad_s(self, ratio: float) -> float:
        return self.engine_speed_rad_s - ratio * self.wheel_speed_rad_s


class StepLoads(NamedTuple):
    """Torques frozen over one integration step (a named tuple: the plant builds one per 1 ms
    step, a third of the cost of a frozen dataclass)."""

    engine_torque_nm: float
    """T_e applied to the crank."""
    clutch_slip_nm: float
    """|T_fc| while slipping, n R_mu(w_fc) F_fc(x_to) >= 0."""
    clutch_capacity_nm: float
    """Largest |T_fc| while locked, n R mu F_fc(x_to) >= 0."""
    road: RoadLoad


class EnergyLedger:
    """Accumulated work and losses [J] since the start of the run.

    Balance: engine_work = delta(kinetic energy) + engine_damping + driveline_damping
    + clutch_slip + rolling + brake + aero + grade (grade = potential energy gained).
    """

    __slots__ = (
        "engine_work_j",
        "engine_damping_j",
        "driveline_damping_j",
        "clutch_slip_j",
        "rolling_j",
        "brake_j",
        "aero_j",
        "grade_j",
    )
    engine_work_j: float
    engine_damping_j: float
    driveline_damping_j: float
    clutch_slip_j: float
    rolling_j: float
    brake_j: float
    aero_j: float
    grade_j: float

    def __init__(self) -> None:
        for name in self.__slots__:
            setattr(self, name, 0.0)

    def as_dict(self) -> dict[str, float]:
        return {name: getattr(self, name) for name in self.__slots__}

    @property
    def losses_j(self) -> float:
        """All dissipated energy except the clutch slip: damping, rolling, brake, aero."""
        return (
            self.engine_damping_j
            + self.driveline_damping_j
            + self.rolling_j
            + self.brake_j
            + self.aero_j
        )


def kinetic_energy_j(c: DrivelineConstants, engine_speed: float, wheel_speed: float) -> float:
    """1/2 J_ef w_e^2 + 1/2 J_v w_w^2 (J_v includes the vehicle's translational m R_w^2)."""
    return 0.5 * c.j_e * engine_speed**2 + 0.5 * c.j_v * wheel_speed**2


@dataclass(frozen=True)
class StepInfo:
    """What happened in one step."""

    clutch_torque_nm: float
    """T_fc at the end of the step (signed, positive from engine to wheels)."""
    clutch_torque_mean_nm: float
    """Time average of T_fc over the step."""
    lockups: int
    breakaways: int
    pieces: int


@dataclass(frozen=True)
class _Mode:
    lock: bool
    hold: bool
    s: float  # slip direction while not locked
    d: float  # wheel direction while not held


def _sign(x: float) -> float:
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


def _forces(c: DrivelineConstants, we: float, ww: float, ld: StepLoads, m: _Mode):
    """Accelerations and constraint torques of a mode at speeds (we, ww).

    Returns (a_e, a_w, t_fc, r_hold): t_fc the clutch torque (needed torque when locked), r_hold
    the torque the held wheel's stiction must supply (positive against forward motion).
    """
    r = c.ratio
    road = ld.road
    fe0 = ld.engine_torque_nm - c.b_e * we
    fw0 = -c.b_v * ww - road.grade_nm - road.aero_coefficient_nm_s2 * ww * abs(ww)
    if m.lock and m.hold:
        tc = fe0
        return 0.0, 0.0, tc, r * tc + fw0
    if m.lock:
        aw = (r * fe0 + fw0 - m.d * road.resistive_nm) / c.j_locked
        ae = r * aw
        return ae, aw, fe0 - c.j_e * ae, 0.0
    tc = m.s * ld.clutch_slip_nm
    ae = (fe0 - tc) / c.j_e
    if m.hold:
        return ae, 0.0, tc, r * tc + fw0
    aw = (r * tc + fw0 - m.d * road.resistive_nm) / c.j_v
    return ae, aw, tc, 0.0


def _build_candidates(c_bd: bool, w_bd: bool, s_sign: float, d_sign: float) -> tuple[_Mode, ...]:
    s_opts = (1.0, -1.0) if c_bd else (s_sign,)
    d_opts = (1.0, -1.0) if w_bd else (d_sign,)
    out = []
    if c_bd and w_bd:
        out.append(_Mode(True, True, 0.0, 0.0))
    if c_bd:
        out.extend(_Mode(True, False, 0.0, d) for d in d_opts)
    if w_bd:
        out.extend(_Mode(False, True, s, 0.0) for s in s_opts)
    out.extend(_Mode(False, False, s, d) for s in s_opts for d in d_opts)
    return tuple(out)


# Every candidate list, built once: (clutch at its boundary, wheel at its boundary, slip sign,
# wheel sign) -> the modes to try, in order (a sign is 0.0 where its boundary makes it moot).
_CANDIDATES = {
    (c_bd, w_bd, s, d): _build_candidates(c_bd, w_bd, s, d)
    for c_bd in (False, True)
    for w_bd in (False, True)
    for s in ((0.0,) if c_bd else (1.0, -1.0, 0.0))
    for d in ((0.0,) if w_bd else (1.0, -1.0, 0.0))
}


def _candidates(c_bd: bool, w_bd: bool, slip: float, ww: float) -> tuple[_Mode, ...]:
    return _CANDIDATES[(c_bd, w_bd, 0.0 if c_bd else _sign(slip), 0.0 if w_bd else _sign(ww))]


def _valid(c, we, ww, ld, m: _Mode, c_bd: bool, w_bd: bool, strict: bool):
    """The forces of mode `m` (`_forces`) if it is consistent, else None."""
    forces = _forces(c, we, ww, ld, m)
    ae, aw, tc, rh = forces
    tol = 1e-12
    if m.lock and abs(tc) > ld.clutch_capacity_nm * (1.0 + tol) + tol:
        return None
    if m.hold and abs(rh) > ld.road.resistive_nm * (1.0 + tol) + tol:
        return None
    if not m.lock and c_bd:
        rel = m.s * (ae - c.ratio * aw)
        if rel < 0.0 or (strict and rel == 0.0):
            return None
    if not m.hold and w_bd:
        rel = m.d * aw
        if rel < 0.0 or (strict and rel == 0.0):
            return None
    return forces


def _select(
    c: DrivelineConstants, we: float, ww: float, locked: bool, held: bool, ld: StepLoads
) -> tuple[_Mode, tuple[float, float, float, float] | None]:
    """The consistent mode, with its forces where the choice computed them (else None)."""
    slip = we - c.ratio * ww
    c_bd = locked or slip == 0.0
    w_bd = held or ww == 0.0
    if not (c_bd or w_bd):  # slipping, wheel turning: the only candidate (signs as `_sign`)
        s = 1.0 if slip > 0.0 else (-1.0 if slip < 0.0 else 0.0)
        d = 1.0 if ww > 0.0 else (-1.0 if ww < 0.0 else 0.0)
        return _CANDIDATES[(False, False, s, d)][0], None
    cands = _candidates(c_bd, w_bd, slip, ww)
    if len(cands) == 1:
        return cands[0], None
    for strict in (True, False):
        for m in cands:
            forces = _valid(c, we, ww, ld, m, c_bd, w_bd, strict)
            if forces is not None:
                return m, forces
    return cands[-1], None  # pragma: no cover - the enumeration always finds a consistent mode


def _advance(c: DrivelineConstants, we: float, ww: float, ld: StepLoads, m: _Mode, tau: float):
    """Implicit-midpoint update of the speeds over ``tau`` in mode ``m`` (torques frozen)."""
    if m.lock and m.hold:
        return 0.0, 0.0
    road = ld.road
    aero = road.aero_coefficient_nm_s2 * ww * abs(ww)
    if m.lock:
        r = c.ratio
        f = r * ld.engine_torque_nm - road.grade_nm - aero - m.d * road.resistive_nm
        jl, bl = c.j_locked, c.b_locked
        ww1 = (jl * ww + tau * (f - 0.5 * bl * ww)) / (jl + 0.5 * tau * bl)
        return r * ww1, ww1
    tc = m.s * ld.clutch_slip_nm
    fe = ld.engine_torque_nm - tc
    j_e, b_e = c.j_e, c.b_e
    we1 = (j_e * we + tau * (fe - 0.5 * b_e * we)) / (j_e + 0.5 * tau * b_e)
    if m.hold:
        return we1, 0.0
    fw = c.ratio * tc - road.grade_nm - aero - m.d * road.resistive_nm
    j_v, b_v = c.j_v, c.b_v
    ww1 = (j_v * ww + tau * (fw - 0.5 * b_v * ww)) / (j_v + 0.5 * tau * b_v)
    return we1, ww1


def _book(c, we0, ww0, we1, ww1, ld: StepLoads, m: _Mode, tau: float, led: EnergyLedger):
    """Accumulate the work of every torque over a piece with the midpoint speeds."""
    if tau <= 0.0:
        return
    wem = 0.5 * (we0 + we1)
    wwm = 0.5 * (ww0 + ww1)
    road = ld.road
    led.engine_work_j += ld.engine_torque_nm * wem * tau
    led.engine_damping_j += c.b_e * wem * wem * tau
    led.driveline_damping_j += c.b_v * wwm * wwm * tau
    if not m.lock:
        led.clutch_slip_j += m.s * ld.clutch_slip_nm * (wem - c.ratio * wwm) * tau
    if not m.hold:
        led.grade_j += road.grade_nm * wwm * tau
        led.rolling_j += m.d * road.rolling_nm * wwm * tau
        led.brake_j += m.d * road.brake_nm * wwm * tau
        led.aero_j += road.aero_coefficient_nm_s2 * ww0 * abs(ww0) * wwm * tau


def _crossing(fun, tau: float, g0: float, g1: float) -> float:
    """Time in (0, tau] where g changes sign, g0 > 0 >= g1 (Illinois regula falsi)."""
    if g0 <= 0.0:
        return tau
    a, b, ga, gb = 0.0, tau, g0, g1
    side = 0
    scale = abs(g0) + abs(g1)
    for _ in range(_ROOT_ITERATIONS):
        t = (a * gb - b * ga) / (gb - ga)
        gt = fun(t)
        if abs(gt) <= 1e-14 * scale or (b - a) <= 1e-15 * tau:
            return t
        if gt > 0.0:
            a, ga = t, gt
            if side == 1:
                gb *= 0.5
            side = 1
        else:
            b, gb = t, gt
            if side == -1:
                ga *= 0.5
            side = -1
    return t


def _first_event(c, we, ww, we1, ww1, ld: StepLoads, m: _Mode, tau: float):
    """The first zero crossing of the slip ("clutch") or wheel speed ("wheel") within ``tau``.

    Returns (time of the piece, event or None): ``tau`` and None if nothing crosses.
    """
    r = c.ratio
    event = None
    t_end = tau
    if not m.lock:
        g0, g1 = m.s * (we - r * ww), m.s * (we1 - r * ww1)
        if g1 <= 0.0:

            def g(t):
                a, b = _advance(c, we, ww, ld, m, t)
                return m.s * (a - r * b)

            t_end = _crossing(g, tau, g0, g1)
            event = "clutch"
    if not m.hold:
        g0, g1 = m.d * ww, m.d * ww1
        if g1 <= 0.0:

            def gw(t):
                return m.d * _advance(c, we, ww, ld, m, t)[1]

            tw = _crossing(gw, tau, g0, g1)
            if event is None or tw < t_end:
                t_end, event = tw, "wheel"
    return t_end, event


def _snap(c, we, ww, locked: bool, held: bool, ld: StepLoads, event: str, led: EnergyLedger):
    """Put the speeds exactly on the constraint an event reached; book the kinetic-energy step."""
    ke0 = kinetic_energy_j(c, we, ww)
    if event == "clutch":
        if held:
            we = 0.0
        else:
            ww = (c.j_e * c.ratio * we + c.j_v * ww) / c.j_locked
            we = c.ratio * ww
        led.clutch_slip_j += ke0 - kinetic_energy_j(c, we, ww)
        return we, ww
    ww = 0.0
    if locked:
        we = 0.0
    lost = ke0 - kinetic_energy_j(c, we, ww)
    res = ld.road.resistive_nm
    share = ld.road.brake_nm / res if res > 0.0 else 0.0
    led.brake_j += share * lost
    led.rolling_j += (1.0 - share) * lost
    return we, ww


def integrate_step(
    c: DrivelineConstants,
    we: float,
    ww: float,
    locked: bool,
    held: bool,
    ld: StepLoads,
    h: float,
    ledger: EnergyLedger,
) -> tuple[float, float, bool, bool, float, float, int, int, int]:
    """`step_driveline` on plain values, for the plant's inner loop.

    Returns (w_e, w_w, locked, held, T_fc at the end, mean T_fc, lockups, breakaways, pieces).
    """
    remaining = h
    lockups = breakaways = pieces = 0
    tc_int = 0.0
    tc_last = 0.0
    while remaining > 0.0 and pieces < _MAX_PIECES:
        pieces += 1
        m, forces = _select(c, we, ww, locked, held, ld)
        if locked and not m.lock:
            breakaways += 1
        if m.lock and not locked:
            lockups += 1
        locked, held = m.lock, m.hold
        if not locked:
            tc_last = m.s * ld.clutch_slip_nm
        else:  # the needed torque: as the mode's choice computed it, or now
            tc_last = (forces if forces is not None else _forces(c, we, ww, ld, m))[2]
        we1, ww1 = _advance(c, we, ww, ld, m, remaining)
        tau, event = remaining, None
        if pieces < _MAX_PIECES and (
            (not locked and m.s * (we1 - c.ratio * ww1) <= 0.0) or (not held and m.d * ww1 <= 0.0)
        ):  # a speed may cross zero within the piece
            tau, event = _first_event(c, we, ww, we1, ww1, ld, m, remaining)
            if event is not None:
                we1, ww1 = _advance(c, we, ww, ld, m, tau)
        _book(c, we, ww, we1, ww1, ld, m, tau, ledger)
        tc_int += tc_last * tau
        we, ww = we1, ww1
        remaining -= tau
        if remaining < 1e-12 * h:
            remaining = 0.0
        if event is not None:
            we, ww = _snap(c, we, ww, locked, held, ld, event, ledger)
    return we, ww, locked, held, tc_last, tc_int / h, lockups, breakaways, pieces


def step_driveline(
    c: DrivelineConstants,
    st: DrivelineState,
    ld: StepLoads,
    h: float,
    ledger: EnergyLedger,
) -> tuple[DrivelineState, StepInfo]:
    """Advance the driveline by ``h`` seconds with the torques ``ld`` frozen.

    Accumulates the energy terms into ``ledger`` and returns the new state and what happened.
    """
    we, ww, locked, held, tc_last, tc_mean, lockups, breakaways, pieces = integrate_step(
        c, st.engine_speed_rad_s, st.wheel_speed_rad_s, st.locked, st.wheel_held, ld, h, ledger
    )
    return DrivelineState(we, ww, locked, held), StepInfo(
        clutch_torque_nm=tc_last,
        clutch_torque_mean_nm=tc_mean,
        lockups=lockups,
        breakaways=breakaways,
        pieces=pieces,
    )
