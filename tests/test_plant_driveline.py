"""Driveline (4)-(8): closed-form solutions, lock-up, break-away, wheel stiction."""

import math

import pytest
from scipy.optimize import brentq

from hil.plant import (
    DrivelineConstants,
    DrivelineState,
    EngineParams,
    RoadLoad,
    StepLoads,
    VehicleParams,
    step_driveline,
)
from hil.plant.driveline import EnergyLedger, kinetic_energy_j

H = 0.001


def first_order(w0: float, force: float, damping: float, inertia: float, t: float) -> float:
    """Closed-form solution of J dw/dt = F - b w with constant F."""
    if damping == 0.0:
        return w0 + force * t / inertia
    w_inf = force / damping
    return w_inf + (w0 - w_inf) * math.exp(-damping * t / inertia)


def consts(b_e: float = 0.03, b_g: float = 0.01) -> DrivelineConstants:
    return DrivelineConstants.from_params(
        VehicleParams(gearbox_damping_nm_s_rad=b_g), EngineParams(damping_nm_s_rad=b_e)
    )


def road(grade=0.0, rolling=0.0, brake=0.0) -> RoadLoad:
    return RoadLoad(grade_nm=grade, rolling_nm=rolling, brake_nm=brake, aero_coefficient_nm_s2=0.0)


def loads(te, slip_nm, cap_nm=None, rd=None) -> StepLoads:
    return StepLoads(
        engine_torque_nm=te,
        clutch_slip_nm=slip_nm,
        clutch_capacity_nm=slip_nm if cap_nm is None else cap_nm,
        road=rd if rd is not None else road(),
    )


def run(c, st, ld, n, ledger=None):
    ledger = ledger if ledger is not None else EnergyLedger()
    states, infos = [st], []
    for _ in range(n):
        st, info = step_driveline(c, st, ld, H, ledger)
        states.append(st)
        infos.append(info)
    return states, infos, ledger


def residual(c, s0, s1, led: EnergyLedger) -> float:
    ke = kinetic_energy_j(c, s1.engine_speed_rad_s, s1.wheel_speed_rad_s) - kinetic_energy_j(
        c, s0.engine_speed_rad_s, s0.wheel_speed_rad_s
    )
    return led.engine_work_j - (ke + led.losses_j + led.clutch_slip_j + led.grade_j)


def test_locked_driveline_under_constant_torque_matches_closed_form():
    # strong damping so that the exponential, not just the slope, is checked
    c = consts(b_e=0.5, b_g=0.2)
    r = c.ratio
    te, grade, rolling = 120.0, 150.0, 51.0
    ww0 = 5.0
    st = DrivelineState(r * ww0, ww0, locked=True)
    ld = loads(te, 425.0, rd=road(grade=grade, rolling=rolling))
    states, infos, led = run(c, st, ld, 3000)
    force = r * te - grade - rolling
    for k in (1, 10, 500, 1500, 3000):
        expected = first_order(ww0, force, c.b_locked, c.j_locked, k * H)
        got = states[k].wheel_speed_rad_s
        assert got == pytest.approx(expected, rel=1e-7), f"w_w after {k} ms"
        assert states[k].engine_speed_rad_s == r * got
        assert states[k].locked
    assert sum(i.breakaways for i in infos) == 0
    assert abs(residual(c, states[0], states[-1], led)) < 1e-9 * led.engine_work_j


def test_slipping_phase_under_constant_torques_matches_closed_form_of_4_5():
    c = consts(b_e=0.5, b_g=0.2)
    r = c.ratio
    te, tfc, grade, rolling = 150.0, 90.0, 80.0, 51.0
    we0, ww0 = 250.0, 2.0  # slip = 250 - 29.6 > 0 throughout the window
    st = DrivelineState(we0, ww0)
    ld = loads(te, tfc, rd=road(grade=grade, rolling=rolling))
    states, infos, led = run(c, st, ld, 400)
    for k in (1, 50, 200, 400):
        t = k * H
        we = first_order(we0, te - tfc, c.b_e, c.j_e, t)  # (4)
        ww = first_order(ww0, r * tfc - grade - rolling, c.b_v, c.j_v, t)  # (5)
        # implicit midpoint: global error ~ t (b/J)^3 h^2 / 12 |w0 - w_inf| (3e-5 rad/s here)
        assert states[k].engine_speed_rad_s == pytest.approx(we, rel=1e-6), f"w_e at {k} ms"
        assert states[k].wheel_speed_rad_s == pytest.approx(ww, rel=1e-7), f"w_w at {k} ms"
        assert not states[k].locked
    assert all(i.clutch_torque_nm == tfc for i in infos)
    assert abs(residual(c, states[0], states[-1], led)) < 1e-9 * led.engine_work_j
    # the dissipation is the integral of T_fc times the slip speed
    slip_int = sum(
        0.5 * (a.slip_rad_s(r) + b.slip_rad_s(r)) * H
        for a, b in zip(states, states[1:], strict=False)
    )
    assert led.clutch_slip_j == pytest.approx(tfc * slip_int, rel=1e-9)


def test_lockup_happens_at_the_zero_crossing_and_holds_without_chattering():
    c = consts()
    r = c.ratio
    te, tfc, cap = 20.0, 80.0, 80.0
    we0, ww0 = 120.0, 7.0
    ld = loads(te, tfc, cap)

    def slip(t):
        return first_order(we0, te - tfc, c.b_e, c.j_e, t) - r * first_order(
            ww0, r * tfc, c.b_v, c.j_v, t
        )

    t_star = brentq(slip, 0.0, 1.0, xtol=1e-15)
    states, infos, led = run(c, DrivelineState(we0, ww0), ld, 2000)
    k_lock = next(k for k, s in enumerate(states) if s.locked)
    assert k_lock == math.floor(t_star / H) + 1, f"lock-up expected in the step containing {t_star}"
    assert sum(i.lockups for i in infos) == 1
    assert sum(i.breakaways for i in infos) == 0
    assert all(s.locked and s.slip_rad_s(r) == 0.0 for s in states[k_lock:])
    # speeds at the end of the locking step: closed form to t*, then locked closed form
    ww_star = first_order(ww0, r * tfc, c.b_v, c.j_v, t_star)
    ww_end = first_order(ww_star, r * te, c.b_locked, c.j_locked, k_lock * H - t_star)
    assert states[k_lock].wheel_speed_rad_s == pytest.approx(ww_end, rel=1e-8)
    # the locked clutch carries T_e - b_e w_e - J_ef dw_e/dt, far below its capacity
    assert 0.0 < infos[-1].clutch_torque_nm < cap
    assert abs(residual(c, states[0], states[-1], led)) < 1e-9 * led.engine_work_j


def test_no_lockup_when_the_needed_torque_exceeds_capacity_slip_reverses():
    c = consts()
    r = c.ratio
    # engine braking hard (-73 Nm) with a weak clutch: at the crossing the locked clutch would
    # have to carry about -55 Nm > 20 Nm, so the slip goes negative instead of locking
    we0 = 100.0
    ww0 = (we0 - 2.0) / r
    states, infos, led = run(c, DrivelineState(we0, ww0), loads(-73.0, 20.0), 200)
    assert not any(s.locked for s in states)
    assert sum(i.lockups for i in infos) == 0
    assert states[-1].slip_rad_s(r) < -10.0
    assert infos[-1].clutch_torque_nm == -20.0
    assert abs(residual(c, states[0], states[-1], led)) < 1e-9 * abs(led.engine_work_j)


def critical_engine_torque(c: DrivelineConstants, ww: float, cap: float, rd: RoadLoad) -> float:
    """T_e at which the locked clutch needs exactly ``cap``: from (4), (5) with w_e = r w_w."""
    r = c.ratio
    fw = -c.b_v * ww - rd.grade_nm - rd.resistive_nm
    fe0 = (cap * c.j_locked + c.j_e * r * fw) / c.j_v
    return fe0 + c.b_e * r * ww


@pytest.mark.parametrize("margin", [-0.5, 0.5])
def test_breakaway_exactly_when_capacity_is_exceeded(margin):
    c = consts()
    r = c.ratio
    cap = 100.0
    rd = road(grade=60.0, rolling=51.0)
    ww0 = 10.0
    te_star = critical_engine_torque(c, ww0, cap, rd)
    st0 = DrivelineState(r * ww0, ww0, locked=True)
    st1, info = step_driveline(c, st0, loads(te_star + margin, cap, cap, rd), H, EnergyLedger())
    if margin < 0.0:
        assert st1.locked and info.breakaways == 0, f"T_e={te_star + margin} must stay locked"
        assert 0.0 < info.clutch_torque_nm <= cap
    else:
        assert not st1.locked and info.breakaways == 1, f"T_e={te_star + margin} must break away"
        assert st1.slip_rad_s(r) > 0.0
        assert info.clutch_torque_nm == cap


def test_breakaway_backwards_under_engine_braking():
    c = consts()
    r = c.ratio
    st0 = DrivelineState(r * 20.0, 20.0, locked=True)
    states, infos, _ = run(c, st0, loads(-73.0, 5.0, 5.0), 20)
    assert infos[0].breakaways == 1
    assert states[-1].slip_rad_s(r) < 0.0
    assert infos[-1].clutch_torque_nm == -5.0


def test_braked_wheel_stands_still_exactly_and_engine_follows_one_dof():
    c = consts()
    te, tfc = 10.0, 30.0
    rd = road(rolling=51.0, brake=1000.0)  # r T_fc = 445 Nm < 1051 Nm: the wheel is held
    states, infos, led = run(c, DrivelineState(90.0, 0.0), loads(te, tfc, rd=rd), 500)
    assert all(s.wheel_speed_rad_s == 0.0 for s in states)
    assert all(s.wheel_held for s in states[1:])
    we = first_order(90.0, te - tfc, c.b_e, c.j_e, 0.5)
    assert states[-1].engine_speed_rad_s == pytest.approx(we, rel=1e-8)
    assert led.brake_j == 0.0 and led.rolling_j == 0.0
    assert abs(residual(c, states[0], states[-1], led)) < 1e-9 * abs(led.engine_work_j)


def test_braking_to_a_stop_never_goes_negative():
    c = consts()
    rd = road(rolling=51.0, brake=1500.0)
    ww0 = 3.0
    states, infos, led = run(c, DrivelineState(90.0, ww0), loads(2.7, 0.0, rd=rd), 1000)
    # closed form of the coast-down: J_v dw/dt = -(T_roll + T_brake) - b_v w
    t_stop = brentq(lambda t: first_order(ww0, -rd.resistive_nm, c.b_v, c.j_v, t), 0.0, 2.0)
    k_stop = next(k for k, s in enumerate(states) if s.wheel_speed_rad_s == 0.0)
    assert k_stop == math.floor(t_stop / H) + 1
    assert min(s.wheel_speed_rad_s for s in states) == 0.0
    assert all(s.wheel_held for s in states[k_stop + 1 :])
    ke0 = 0.5 * c.j_v * ww0**2
    # all the vehicle's kinetic energy went into the brake and the rolling resistance
    assert led.brake_j + led.rolling_j + led.driveline_damping_j == pytest.approx(ke0, rel=1e-9)
    assert led.brake_j / led.rolling_j == pytest.approx(1500.0 / 51.0, rel=1e-6)


def test_roll_back_on_a_grade_when_the_brake_is_too_weak():
    c = consts()
    grade, rolling, brake = 340.0, 51.0, 100.0
    rd = road(grade=grade, rolling=rolling, brake=brake)
    states, _, led = run(c, DrivelineState(84.0, 0.0), loads(2.5, 0.0, rd=rd), 500)
    # rolling backwards, the Coulomb parts act forwards: J_v dw/dt = -grade + rolling + brake - b w
    ww = first_order(0.0, -grade + rolling + brake, c.b_v, c.j_v, 0.5)
    assert ww < 0.0
    assert states[-1].wheel_speed_rad_s == pytest.approx(ww, rel=1e-8)
    assert led.grade_j < 0.0  # potential energy lost
    assert led.brake_j > 0.0 and led.rolling_j > 0.0  # still dissipative


def test_held_wheel_breaks_loose_when_the_grade_wins():
    c = consts()
    states, _, _ = run(
        c, DrivelineState(84.0, 0.0), loads(2.5, 0.0, rd=road(340.0, 51.0, 300.0)), 50
    )
    assert all(s.wheel_speed_rad_s == 0.0 for s in states)
    states, _, _ = run(c, states[-1], loads(2.5, 0.0, rd=road(340.0, 51.0, 280.0)), 50)
    assert states[-1].wheel_speed_rad_s < 0.0
