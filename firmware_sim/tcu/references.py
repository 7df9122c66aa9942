"""Launch references of the TCU: the no-lurch engine- and clutch-speed plan of one launch.

The references (`LaunchPlan.references`), with t measured from the launch start for the engine
and t_c from the clutch start (the brake released) for the clutch, T the planned engagement time
(counted from the clutch start) and w_L the launch speed (both from the pedal):

    w_c_ref  = w_c0 + a_c g(t_c),  g = t_c^2 / (2 tau) (t_c < tau),  t_c - tau / 2 (t_c >= tau)
    w_hold   = w_e0 + (w_L - w_e0) S(t / T_rise)
    b        = Q((t_c - (T - L)) / L)
    w_e_ref  = (1 - b) w_hold + b w_c_ref                       (t_c <= T)
             = w_c_ref - min(k_push (t_c - T), s_push)           (t_c > T)

with S the smoothstep 3s^2 - 2s^3 and Q the smootherstep 6s^5 - 15s^4 + 10s^3 (both clipped to
[0, 1]; Q's slope vanishes to second order at its ends, so the slip reference is flat over the
last frames before the lock-up, not only at it) and a_c = (w_L - w_c0) / (T - tau / 2),
so that w_c_ref(T) = w_L. The clutch-speed reference starts with zero acceleration and ends on
the vehicle's acceleration a_c: its jerk-limited start makes the vehicle's jerk
j = R_w a_c / (r1 rd tau), which the plan holds at the pedal's design jerk j_p
(`plan_jerk_m_s3`): tau = T - sqrt(T^2 - 2 k dw) with k = R_w / (r1 rd j_p) and dw = w_L - w_c0,
at least clutch_jerk_time_s, and T at least sqrt(2 k dw) (the shortest engagement at that jerk:
a full-pedal launch reaches a higher launch speed, so its T is not the pedal's nominal one when
that would take more jerk); where a_c would pass launch_accel_max_m_s2 (at the vehicle), it is
that acceleration, reached at the design jerk, and T the time the speed gain takes at it (what
the engine's torque carries at lock-up with the vehicle: about 6 m/s^2 at full pedal in the
heavier cars; the plant has no traction limit, a real tyre would slip first). The engine rises to
the launch speed in T_rise and is blended onto the clutch reference over the last L =
slip_close_time_s. The slip reference (1 - b)(w_hold - w_c_ref) and its derivative are both
zero at T (b(T) = 1, b'(T) = 0): the no-lurch lock-up, at which the engine is already
accelerating with the vehicle (w_e_ref'(T) = w_c_ref'(T) = a_c), so the acceleration continues
through the lock-up instead of dipping. A tracking error can leave the slip hanging just above
zero at T (the slip approaches zero asymptotically and the clutch never locks): after T the slip
reference lands, lockup_landing_s before T, on the line k_push (T - t) (k_push =
lockup_push_rad_s2) and goes on down after T at lockup_push_after_rad_s2, to -s_push =
-lockup_push_max_rad_s: the slip crosses zero at a small rate, and a slip that a tracking error
leaves just above zero at T is pushed through it sooner.

While the driver is still releasing the brake (a hill start) the clutch start waits: the
clutch-speed reference stays at w_c0, so the MPC does not wind the clutch torque up against the
brake; it only keeps (14), w_c >= 0, which pre-loads the clutch against the grade (hill hold).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from firmware_sim._checks import (
    require,
    require_below,
    require_finite,
    require_non_negative,
    require_positive,
)
from firmware_sim.tcu.params import TcuParams

__all__ = [
    "LaunchPlan",
    "engagement_time_s",
    "launch_speed_rad_s",
    "plan_jerk_m_s3",
    "plan_launch",
    "ramp_towards",
    "smootherstep",
    "smoothstep",
]

FloatArray = NDArray[np.float64]


def smoothstep(s: ArrayLike) -> FloatArray:
    """3 s^2 - 2 s^3 on s clipped to [0, 1]: 0 -> 1 with zero slope at both ends."""
    s = np.minimum(np.maximum(np.asarray(s, dtype=np.float64), 0.0), 1.0)
    return s * s * (3.0 - 2.0 * s)


def _smoothstep_slope(s: ArrayLike) -> FloatArray:
    """d smoothstep / ds (zero outside [0, 1])."""
    s = np.asarray(s, dtype=np.float64)
    inside = (s > 0.0) & (s < 1.0)
    return np.where(inside, 6.0 * s * (1.0 - s), 0.0)


def smootherstep(s: ArrayLike) -> FloatArray:
    """6 s^5 - 15 s^4 + 10 s^3 on s clipped to [0, 1]: 0 -> 1 with zero slope and curvature at
    both ends."""
    s = np.minimum(np.maximum(np.asarray(s, dtype=np.float64), 0.0), 1.0)
    return s * s * s * (s * (6.0 * s - 15.0) + 10.0)


def _smootherstep_slope(s: ArrayLike) -> FloatArray:
    """d smootherstep / ds (zero outside [0, 1])."""
    s = np.asarray(s, dtype=np.float64)
    inside = (s > 0.0) & (s < 1.0)
    return np.where(inside, 30.0 * (s * (1.0 - s)) * (s * (1.0 - s)), 0.0)


def ramp_towards(value: float, target: float, max_step: float) -> float:
    """value moved towards target by at most max_step (>= 0)."""
    require(max_step >= 0.0 and math.isfinite(max_step), "max_step", max_step, "be finite and >= 0")
    return value + min(max(target - value, -max_step), max_step)


def launch_speed_rad_s(params: TcuParams, pedal_pct: float) -> float:
    """Engine launch speed w_L for a pedal position: linear from the min (0 %) to the max (100 %)."""
    f = min(max(pedal_pct, 0.0), 100.0) / 100.0
    return params.launch_speed_min_rad_s + f * (
        params.launch_speed_max_rad_s - params.launch_speed_min_rad_s
    )


def engagement_time_s(params: TcuParams, pedal_pct: float, slope_rad: float = 0.0) -> float:
    """Planned engagement time T (launch start to lock-up): from the max (0 %) to the min (100 %),
    longer uphill by `engagement_time_per_slope_s_rad` (the clutch carries the grade's torque
    besides the launch's: the same plan would make steeper torque moves, i.e. more jerk)."""
    f = min(max(pedal_pct, 0.0), 100.0) / 100.0
    uphill = min(max(slope_rad, 0.0), 0.5) * params.engagement_time_per_slope_s_rad
    return (
        uphill
        + params.engagement_time_max_s
        - f * (params.engagement_time_max_s - params.engagement_time_min_s)
    )


def plan_jerk_m_s3(params: TcuParams, pedal_pct: float) -> float:
    """The plan's design jerk j_p [m/s^3] for a pedal position: plan_jerk_m_s3 up to
    plan_jerk_pedal_pct, rising linearly to plan_jerk_full_pedal_m_s3 at 100 % (a driver who
    floors the pedal asks for a brisk launch; the jerk goal there is 15 m/s^3, 10 below)."""
    start = params.plan_jerk_pedal_pct
    f = min(max(pedal_pct - start, 0.0), 100.0 - start) / max(100.0 - start, 1e-9)
    return params.plan_jerk_m_s3 + f * (params.plan_jerk_full_pedal_m_s3 - params.plan_jerk_m_s3)


def _jerk_limited(
    params: TcuParams, engagement_s: float, speed_gain_rad_s: float, jerk_m_s3: float
) -> tuple[float, float]:
    """(T, tau) of a plan that gains speed_gain_rad_s at the clutch at most at jerk_m_s3 and
    at most at launch_accel_max_m_s2 (the module doc): T at least the shortest engagement at
    that jerk whose ramp ends accel_settle_s (s) before T, tau from the quadratic
    (T - tau = sqrt(T^2 - 2 k dw) >= s: T^2 >= 2 k dw + s^2; and T >= clutch_jerk_time_s + s,
    the shortest ramp); where that ends above the
    acceleration, the ramp rises to it (tau = a_max / j) and T is what the gain then takes at
    it, at least tau + s (then at less than a_max)."""
    to_clutch = params.total_ratio / params.wheel_radius_m  # vehicle m/s -> clutch rad/s
    gain = max(speed_gain_rad_s, 0.0)
    settle = params.accel_settle_s
    two_k_dw = 2.0 * gain / (to_clutch * jerk_m_s3)
    # tau is at least clutch_jerk_time_s too: T keeps the settling after that one as well
    big_t = max(
        engagement_s,
        math.sqrt(two_k_dw + settle * settle),
        params.clutch_jerk_time_s + settle,
    )
    tau = max(big_t - math.sqrt(max(big_t * big_t - two_k_dw, 0.0)), params.clutch_jerk_time_s)
    a_max = params.launch_accel_max_m_s2 * to_clutch
    if gain > a_max * (big_t - 0.5 * tau):
        tau = max(params.launch_accel_max_m_s2 / jerk_m_s3, params.clutch_jerk_time_s)
        big_t = max(gain / a_max + 0.5 * tau, tau + settle)
    return big_t, tau


@dataclass(frozen=True)
class LaunchPlan:
    """The engine- and clutch-speed references of one launch (see the module docstring).

    start_time_s: launch start [s] (TCU time); clutch_start_time_s: start of the clutch-speed
    reference (brake released) [s], inf while it has not started; engine_speed_start_rad_s,
    clutch_speed_start_rad_s: w_e0, w_c0; launch_speed_rad_s: w_L; engagement_time_s: T (from
    the clutch start); engine_rise_time_s: T_rise; clutch_jerk_time_s: tau; slip_close_time_s:
    L; push_rate_rad_s2, push_max_rad_s: k_push, s_push (after T); min_slip_rad_s: the launch
    speed is at least w_c0 + min_slip_rad_s (a rolling start still gets a positive slip);
    jerk_m_s3: the design jerk j_p the plan was made for (0: none given); landing_time_s: T_land,
    the blend ends this long before T, the slip then lands on the line (module doc);
    push_after_rad_s2: the line's slope after T (a slip left above zero at T crosses it sooner).
    """

    start_time_s: float
    clutch_start_time_s: float
    engine_speed_start_rad_s: float
    clutch_speed_start_rad_s: float
    launch_speed_rad_s: float
    engagement_time_s: float
    engine_rise_time_s: float
    clutch_jerk_time_s: float
    slip_close_time_s: float
    push_rate_rad_s2: float = 0.0
    push_max_rad_s: float = 0.0
    min_slip_rad_s: float = 0.0
    jerk_m_s3: float = 0.0
    landing_time_s: float = 0.0
    push_after_rad_s2: float = 0.0

    def __post_init__(self) -> None:
        for name in (
            "start_time_s",
            "engine_speed_start_rad_s",
            "clutch_speed_start_rad_s",
            "launch_speed_rad_s",
        ):
            require_finite(f"LaunchPlan.{name}", getattr(self, name))
        t_c = self.clutch_start_time_s
        require(
            not math.isnan(t_c) and t_c >= self.start_time_s,
            "LaunchPlan.clutch_start_time_s",
            t_c,
            f"be >= start_time_s={self.start_time_s!r} (inf: not started)",
        )
        for name in ("engagement_time_s", "engine_rise_time_s", "clutch_jerk_time_s"):
            require_positive(f"LaunchPlan.{name}", getattr(self, name))
        for name in (
            "push_rate_rad_s2",
            "push_max_rad_s",
            "min_slip_rad_s",
            "jerk_m_s3",
            "landing_time_s",
            "push_after_rad_s2",
        ):
            require_non_negative(f"LaunchPlan.{name}", getattr(self, name))
        require(
            0.0 < self.slip_close_time_s < self.engagement_time_s - self.landing_time_s,
            "LaunchPlan.slip_close_time_s",
            self.slip_close_time_s,
            f"lie in (0, engagement_time_s - landing_time_s={self.engagement_time_s!r} - "
            f"{self.landing_time_s!r})",
        )
        require_below(
            "LaunchPlan.clutch_jerk_time_s",
            self.clutch_jerk_time_s,
            "2 engagement_time_s",
            2.0 * self.engagement_time_s,
        )

    @property
    def clutch_started(self) -> bool:
        return math.isfinite(self.clutch_start_time_s)

    @property
    def clutch_accel_rad_s2(self) -> float:
        """a_c = (w_L - w_c0) / (T - tau / 2), at least 0: the clutch-speed reference's slope."""
        span = self.engagement_time_s - 0.5 * self.clutch_jerk_time_s
        return max(self.launch_speed_rad_s - self.clutch_speed_start_rad_s, 0.0) / span

    @property
    def lockup_time_s(self) -> float:
        """Planned lock-up instant [s] (TCU time; inf before the clutch start)."""
        return self.clutch_start_time_s + self.engagement_time_s

    def samples(self, times_s: Iterable[float]) -> list[tuple[float, float, float, float]]:
        """(w_e_ref, w_c_ref, d w_e_ref / dt, d w_c_ref / dt) at each TCU time [s]: the module
        doc's equations in scalar arithmetic, one time after the other (what the TCU evaluates
        every step over its horizon; a C port's loop). The references are clipped at 0, the
        rates not. Each value is the same IEEE operations in the same order as the vectorised
        form of `references_and_rates` would make of it (min/max written as comparisons,
        NaN kept as numpy keeps it), evaluated only in the branch that the time falls in."""
        start, c_start = self.start_time_s, self.clutch_start_time_s
        started = c_start < math.inf
        tau, big_t, close = self.clutch_jerk_time_s, self.engagement_time_s, self.slip_close_time_s
        a_c = self.clutch_accel_rad_s2 if started else 0.0
        w_c0 = self.clutch_speed_start_rad_s
        w0, rise = self.engine_speed_start_rad_s, self.engine_rise_time_s
        span = self.launch_speed_rad_s - w0
        two_tau, half_tau = 2.0 * tau, 0.5 * tau
        blend_start = big_t - self.landing_time_s - close
        k_push, s_push = self.push_rate_rad_s2, self.push_max_rad_s
        k_after = self.push_after_rad_s2
        out = []
        for t_abs in times_s:
            t = t_abs - start  # max(., 0) as a comparison (NaN kept)
            if t < 0.0:
                t = 0.0
            t_c = 0.0
            if started:
                t_c = t_abs - c_start
                if t_c < 0.0:
                    t_c = 0.0
            w_c = w_c0 + a_c * (t_c * t_c / two_tau if t_c < tau else t_c - half_tau)
            r = t_c / tau
            dw_c = a_c * (1.0 if 1.0 < r else r)
            # the landing line l(t_c) and its slope: k_push before T, k_after after it
            k_line = k_push if t_c <= big_t else k_after
            land = k_line * (big_t - t_c)
            dland = -k_line
            if land < -s_push:
                land, dland = -s_push, 0.0
            s = (t_c - blend_start) / close
            if s >= 1.0:  # landed: the slip on the line, through zero at T
                w_e = w_c + land
                dw_e = dw_c + dland
            else:  # `_smooth_and_slope` written out twice (no call per sample)
                s_e = t / rise
                if 0.0 < s_e < 1.0:
                    w_hold = w0 + span * (s_e * s_e * (3.0 - 2.0 * s_e))
                    dw_hold = span * (6.0 * s_e * (1.0 - s_e)) / rise
                else:
                    s_e = 0.0 if s_e < 0.0 else (1.0 if 1.0 < s_e else s_e)  # min(max(s, 0), 1)
                    w_hold = w0 + span * (s_e * s_e * (3.0 - 2.0 * s_e))
                    dw_hold = span * 0.0 / rise
                if 0.0 < s:
                    b = s * s * s * (s * (6.0 * s - 15.0) + 10.0)
                    db = 30.0 * (s * (1.0 - s)) * (s * (1.0 - s)) / close
                else:
                    s = 0.0
                    b, db = s * s * s * (s * (6.0 * s - 15.0) + 10.0), 0.0 / close
                w_line = w_c + land
                w_e = (1.0 - b) * w_hold + b * w_line
                dw_e = (1.0 - b) * dw_hold + b * (dw_c + dland) + db * (w_line - w_hold)
            out.append((w_e if w_e > 0.0 else 0.0, w_c if w_c > 0.0 else 0.0, dw_e, dw_c))
        return out

    def _terms(self, time_s: ArrayLike, rates: bool) -> dict[str, FloatArray]:
        """w_e, w_c (and, with rates, their time derivatives) at TCU times time_s, unclipped
        (vectorised; the scalar form is `samples`)."""
        t_abs = np.asarray(time_s, dtype=np.float64)
        t = np.maximum(t_abs - self.start_time_s, 0.0)
        if self.clutch_started:
            t_c = np.maximum(t_abs - self.clutch_start_time_s, 0.0)
        else:
            t_c = np.zeros_like(t)
        tau, big_t, close = self.clutch_jerk_time_s, self.engagement_time_s, self.slip_close_time_s
        a_c = self.clutch_accel_rad_s2 if self.clutch_started else 0.0
        w_c = self.clutch_speed_start_rad_s + a_c * np.where(
            t_c < tau, t_c * t_c / (2.0 * tau), t_c - 0.5 * tau
        )
        w0, w_l, rise = (
            self.engine_speed_start_rad_s,
            self.launch_speed_rad_s,
            self.engine_rise_time_s,
        )
        w_hold = w0 + (w_l - w0) * smoothstep(t / rise)
        k_push, s_push = self.push_rate_rad_s2, self.push_max_rad_s
        k_line = np.where(t_c <= big_t, k_push, self.push_after_rad_s2)
        land_raw = k_line * (big_t - t_c)
        land = np.where(land_raw < -s_push, -s_push, land_raw)
        s_b = (t_c - (big_t - self.landing_time_s - close)) / close
        b = smootherstep(s_b)
        landed = s_b >= 1.0
        w_line = w_c + land
        out = {"w_e": np.where(landed, w_line, (1.0 - b) * w_hold + b * w_line), "w_c": w_c}
        if rates:
            dw_c = a_c * np.minimum(t_c / tau, 1.0)
            dw_hold = (w_l - w0) * _smoothstep_slope(t / rise) / rise
            db = _smootherstep_slope(s_b) / close
            dland = np.where(land_raw < -s_push, 0.0, -k_line)
            out["dw_c"] = dw_c
            out["dw_e"] = np.where(
                landed,
                dw_c + dland,
                (1.0 - b) * dw_hold + b * (dw_c + dland) + db * (w_line - w_hold),
            )
        return out

    def references(self, time_s: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """(w_e_ref, w_c_ref) [rad/s] at TCU times time_s (vectorised); both >= 0."""
        terms = self._terms(time_s, rates=False)
        return np.maximum(terms["w_e"], 0.0), np.maximum(terms["w_c"], 0.0)

    def reference_rates(self, time_s: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """(d w_e_ref / dt, d w_c_ref / dt) [rad/s^2] at TCU times time_s (vectorised): what the
        input feed-forward of the MPC is built from (`firmware_sim.tcu.feedforward`)."""
        terms = self._terms(time_s, rates=True)
        return terms["dw_e"], terms["dw_c"]

    def references_and_rates(
        self, time_s: ArrayLike
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """`references` and `reference_rates` at the same times in one evaluation:
        (w_e_ref, w_c_ref, d w_e_ref / dt, d w_c_ref / dt)."""
        terms = self._terms(time_s, rates=True)
        w_e, w_c = np.maximum(terms["w_e"], 0.0), np.maximum(terms["w_c"], 0.0)
        return w_e, w_c, terms["dw_e"], terms["dw_c"]

    def slip_reference(self, time_s: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """(slip_ref, d slip_ref / dt) [rad/s, rad/s^2] at TCU times time_s (vectorised).

        Both reach zero at the planned lock-up instant: the no-lurch condition.
        """
        terms = self._terms(time_s, rates=True)
        return terms["w_e"] - terms["w_c"], terms["dw_e"] - terms["dw_c"]

    def with_clutch_start(self, time_s: float, clutch_speed_rad_s: float) -> LaunchPlan:
        """The plan with the clutch-speed reference starting at time_s from that speed."""
        w_c0 = max(clutch_speed_rad_s, 0.0)
        return replace(
            self,
            clutch_start_time_s=time_s,
            clutch_speed_start_rad_s=w_c0,
            launch_speed_rad_s=max(self.launch_speed_rad_s, w_c0 + self.min_slip_rad_s),
        )


def plan_launch(
    params: TcuParams,
    start_time_s: float,
    pedal_pct: float,
    engine_speed_rad_s: float,
    clutch_speed_rad_s: float,
    clutch_start_time_s: float | None = None,
    slope_rad: float = 0.0,
) -> LaunchPlan:
    """The launch plan for a pedal position from the speeds at the launch start (pure).

    clutch_start_time_s: when the clutch-speed reference starts (None: not yet, the brake is
    still being released); slope_rad: the road's slope (`engagement_time_s`).
    """
    for name, v in (
        ("start_time_s", start_time_s),
        ("pedal_pct", pedal_pct),
        ("engine_speed_rad_s", engine_speed_rad_s),
        ("clutch_speed_rad_s", clutch_speed_rad_s),
    ):
        require_finite(f"plan_launch: {name}", v)
    w_c0 = max(clutch_speed_rad_s, 0.0)
    w_launch = max(launch_speed_rad_s(params, pedal_pct), w_c0 + params.launch_min_slip_rad_s)
    jerk = plan_jerk_m_s3(params, pedal_pct)
    big_t, tau = _jerk_limited(
        params,
        engagement_time_s(params, pedal_pct, slope_rad if math.isfinite(slope_rad) else 0.0),
        w_launch - w_c0,
        jerk,
    )
    return LaunchPlan(
        start_time_s=start_time_s,
        clutch_start_time_s=math.inf if clutch_start_time_s is None else clutch_start_time_s,
        engine_speed_start_rad_s=max(engine_speed_rad_s, 0.0),
        clutch_speed_start_rad_s=w_c0,
        launch_speed_rad_s=w_launch,
        engagement_time_s=big_t,
        engine_rise_time_s=params.engine_rise_time_s,
        clutch_jerk_time_s=tau,
        slip_close_time_s=params.slip_close_time_s,
        push_rate_rad_s2=params.lockup_push_rad_s2,
        push_max_rad_s=params.lockup_push_max_rad_s,
        min_slip_rad_s=params.launch_min_slip_rad_s,
        jerk_m_s3=jerk,
        landing_time_s=params.lockup_landing_s,
        push_after_rad_s2=params.lockup_push_after_rad_s2,
    )
