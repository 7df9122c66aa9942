"""The engine-torque request's limits: (10) and (12) on what the TCU sends, through the ECU's lag."""

from __future__ import annotations

from firmware_sim.tcu.params import TcuParams

__all__ = ["first_move_bounds", "request_window"]


def request_window(origin_nm: float, p: TcuParams) -> tuple[float, float]:
    """Where this step's torque request may lie: (10) and within the rate (12) of `origin_nm`
    (the last request, or the applied torque if none was sent), less the bus resolution."""
    step = p.mpc.engine_torque_rate_max_nm_per_step - p.torque_request_resolution_nm
    lo = max(origin_nm - step, p.mpc.engine_torque_min_nm)
    hi = min(origin_nm + step, p.mpc.engine_torque_max_nm)
    if lo > hi:  # the origin is outside (10): the nearest bound
        lo = hi = min(max(origin_nm, p.mpc.engine_torque_min_nm), p.mpc.engine_torque_max_nm)
    return lo, hi


def first_move_bounds(
    te_now: float, req_lo: float, req_hi: float, lag_gain: float, rate_nm: float
) -> tuple[float, float]:
    """The request window through the ECU's lag (gain 1 - exp(-dt / lag)): the range of first
    engine moves T_e* whose request lies in [req_lo, req_hi], met with the rate window
    T_e,k +- rate_nm of (12) (the nearest point of that window if they do not meet, e.g. after
    the ECU's idle floor has raised the torque)."""
    lo, hi = te_now + lag_gain * (req_lo - te_now), te_now + lag_gain * (req_hi - te_now)
    r_lo, r_hi = te_now - rate_nm, te_now + rate_nm
    if lo > r_hi or hi < r_lo:
        lo = hi = r_hi if lo > r_hi else r_lo
    return max(lo, r_lo), min(hi, r_hi)
