"""What the TCU knows of its clutch, and how it keeps it up to date.

`ClutchAdaptation` holds the kiss point and the friction scale the clutch map (1)-(3) uses, and
the three ways they are learned and watched:

- the standstill learning (`firmware_sim.tcu.learning`): due at key-on, after every launch
  (the stop that follows re-learns), after a drag and after a learning that failed (a fault,
  too many lost frames: up to `LearnParams.max_attempts` at one stop); it starts once the car
  has stood for `LearnParams.standstill_steps` with the engine at idle, no pedal and no launch
  request, where the brake holds enough, the estimator settled; a launch request ends it at
  once (the launch takes the best estimate so far: INTERRUPTED);
- the slip-phase identification (`firmware_sim.tcu.clutch_ident`) during every launch, with the
  learning's result as its prior;
- the drag monitor at standstill (IDLE, not learning, the bearing commanded at least
  `drag_gap_mm` below the kiss-point estimate): the torque estimate above `drag_torque_nm` (times
  the crank sensor's measured noise over the nominal, if that is more: at twice the rig's noise
  3 Nm for 5 frames was a false drag, the launch then on a kiss point 0.73 mm low) for
  `drag_steps`, or the wheel creeping forward: a DRAG fault (the supervisor opens the clutch),
  held until the bearing is measured open; a re-learning follows.

Until the first learning the bearing parks at the identification's lower bound less
`park_below_lower_mm`, never at an unverified guess. The map uses the estimates through slew
limits (a jump of either would be a step of the clutch torque, i.e. a jerk; faster while the
wheel stands). No plant truth is read anywhere.
"""

from __future__ import annotations

import math
from collections import deque

from firmware_sim._checks import is_finite_number
from firmware_sim.tcu.clutch_fit import ClutchFit, FitPrior
from firmware_sim.tcu.clutch_ident import ClutchIdentifier
from firmware_sim.tcu.clutch_map import throwout_for_torque_scalar_mm
from firmware_sim.tcu.io import TcuInputs
from firmware_sim.tcu.learning import LearnSample, StandstillLearning, creeping
from firmware_sim.tcu.params import TcuParams
from firmware_sim.tcu.references import ramp_towards
from firmware_sim.values import LearnState, TcuState


def _number(value: object) -> float:
    return value if is_finite_number(value) else math.nan


__all__ = ["ClutchAdaptation"]


class ClutchAdaptation:
    """The clutch's kiss point and friction scale: learned, identified, watched, used."""

    def __init__(self, params: TcuParams) -> None:
        p = self.params = params
        lp = p.learn
        self._fit = p.fit_params()
        prior = FitPrior(p.kisspoint_initial_mm, 1.0, lp.stored_kiss_std_mm, lp.stored_scale_std)
        self.ident = ClutchIdentifier(p.ident, self._fit, p.clutch_map, prior)
        self.learning = StandstillLearning.for_engine(
            lp,
            p.clutch_map,
            self._fit,
            p.j_ef_kg_m2,
            p.b_e_nm_s_rad,
            p.dt_s,
            p.idle_speed_rad_s,
        )
        self.kiss_used_mm = p.kisspoint_initial_mm
        self.scale_used = 1.0
        self.state = LearnState.NOT_LEARNED
        self.learn_count = 0
        self.last_fit: ClutchFit | None = None
        self._due = True
        self._attempts = 0  # failed learnings since the last launch, drag or success
        self._fitted = True  # the last learning's samples are fitted
        self._learned = False  # a learning has succeeded since the last drag / key-on
        self._standing = 0
        self._steps = 0
        self._drag_steps = 0
        self._idle_steps = 0
        self.drag_active = False
        self.noise_ratio = 1.0
        """The crank sensor's measured noise over the nominal (the app's, every step): the drag
        threshold grows with it (a noisier estimate is no drag)."""
        self._wheel: deque[float] = deque(maxlen=lp.creep_steps)

    # -- the estimates ------------------------------------------------------------------------
    @property
    def kiss_estimate_mm(self) -> float:
        return self.ident.kiss_mm

    @property
    def scale_estimate(self) -> float:
        return self.ident.scale

    @property
    def kiss_std_mm(self) -> float:
        return self.ident.kiss_std_mm

    def slew(self, standstill: bool) -> None:
        """The map's kiss point and friction scale one step towards the estimates."""
        p = self.params
        rate = p.kisspoint_slew_standstill_mm_s if standstill else p.kisspoint_slew_mm_s
        self.kiss_used_mm = ramp_towards(self.kiss_used_mm, self.kiss_estimate_mm, rate * p.dt_s)
        rate = p.friction_slew_standstill_per_s if standstill else p.friction_slew_per_s
        self.scale_used = ramp_towards(self.scale_used, self.scale_estimate, rate * p.dt_s)

    # -- standstill ----------------------------------------------------------------------------
    def start_mm(self) -> float:
        """Where the bearing waits for (and starts) the next learning."""
        lp, ident = self.params.learn, self.params.ident
        lowest = max(ident.lower_mm - lp.park_below_lower_mm, 0.0)
        if not self._learned:
            return lowest
        return max(lowest, self.kiss_estimate_mm - lp.relearn_margin_mm)

    def park_mm(self) -> float:
        """The bearing's position in IDLE: the learning's start while one is due, else a
        standby gap below the kiss point in use."""
        if self._due or not self._learned:
            return self.start_mm()
        return max(self.kiss_used_mm - self.params.standby_gap_mm, 0.0)

    def standing(self, wheel_speed_rad_s: float, fresh: bool = True) -> bool:
        """Count the steps the wheel stands (within the standstill band); True once long enough.
        A new reading (`fresh`) goes to the creep monitor."""
        lp = self.params.learn
        self._steps += 1
        standing = abs(wheel_speed_rad_s) < self.params.wheel_standstill_rad_s
        self._standing = self._standing + 1 if standing else 0
        if fresh and math.isfinite(wheel_speed_rad_s):
            self._wheel.append(wheel_speed_rad_s)
        return self._standing >= lp.standstill_steps and self._steps > lp.settle_steps

    def wants_learning(
        self, standing: bool, engine_speed_rad_s: float, quiet: bool, held_nm: float
    ) -> bool:
        """A learning is due and may start now (`quiet`: no pedal, no launch request, every
        input valid, the bearing at the start position; `held_nm`: `learn_limit_nm`, at least
        `LearnParams.min_limit_nm`: the approach's overshoot must not break the wheel away)."""
        p = self.params
        band = p.learn.idle_band_frac * p.idle_speed_rad_s
        at_idle = abs(engine_speed_rad_s - p.idle_speed_rad_s) <= band
        held = held_nm >= p.learn.min_limit_nm
        settled = self._idle_steps >= p.learn.idle_settle_steps  # the estimator, after a fault
        ready = standing and quiet and at_idle and held and settled
        return self._due and ready and not self.drag_active

    def learn_limit_nm(self, brake_pct: float, slope_rad: float) -> float:
        """The learning's torque at the clutch for this brake and road (`torque_limit_nm`)."""
        p = self.params
        return self.learning.torque_limit_nm(
            _number(brake_pct),
            0.0 if not math.isfinite(slope_rad) else slope_rad,
            p.vehicle_mass_kg,
            p.wheel_radius_m,
            p.rolling_coefficient,
            p.total_ratio,
        )

    def start_learning(self, brake_pct: float, slope_rad: float) -> None:
        limit = self.learn_limit_nm(brake_pct, slope_rad)
        # where the kiss point is expected (learned, or bounded by a drag; not a stored guess)
        known = self.kiss_std_mm <= self.params.learn.relearn_kiss_std_mm
        self.learning.start(self.start_mm(), limit, self.kiss_estimate_mm if known else math.inf)
        self._fitted = False
        self.state = LearnState.LEARNING

    def learning_step(self, sample: LearnSample) -> float:
        """The bearing command of a learning step (the sweep may end in it: then the fit)."""
        command = self.learning.step(sample)
        if self.learning.releasing and not self._fitted:
            self._fit_learning()
        return command

    @property
    def predicts_torque(self) -> bool:
        """The map may predict the clutch torque's change (the estimator's known input): not
        while a learning sweeps (its kiss point is what is being learned)."""
        return not self.learning.active or self._fitted

    def end_learning(self, interrupted: bool) -> None:
        """The learning is over (done, a launch request, a fault): fitted if not yet."""
        self.learning.stop("launch request" if interrupted else "ended")
        if self._fitted:
            return
        self._fit_learning()
        if interrupted:
            self.state = LearnState.INTERRUPTED

    def _fit_learning(self) -> None:
        """Fit what the learning took; the estimates follow a fit that is good enough (the
        sweep's end: the release already runs with the new map)."""
        lp = self.params.learn
        self._fitted = True
        kiss_std, scale_std = (
            (lp.relearn_kiss_std_mm, lp.relearn_scale_std)
            if self._learned
            else (lp.stored_kiss_std_mm, lp.stored_scale_std)
        )
        prior = FitPrior(self.kiss_estimate_mm, self.scale_estimate, kiss_std, scale_std)
        fit = self.learning.finish((self.kiss_estimate_mm, self.scale_estimate), prior)
        self.last_fit = fit
        self._due = False
        if fit is None or not fit.status.updates_estimate:
            self.state = LearnState.FAILED
            self._attempts += (
                1  # tried again at this stop (a fault, lost frames), up to max_attempts
            )
            self._due = self._attempts < lp.max_attempts
            return
        self._attempts = 0
        self.ident.set_estimate(
            FitPrior(fit.kiss_mm, fit.scale, max(fit.kiss_std_mm, 0.01), max(fit.scale_std, 0.02))
        )
        # the map takes the learned values at once: the learning, not the map, commands the
        # bearing now, so nothing steps (and the release's torque is predicted with them)
        self.kiss_used_mm, self.scale_used = fit.kiss_mm, fit.scale
        self._learned = True
        self.learn_count += 1
        self.state = LearnState.LEARNED

    # -- launches ------------------------------------------------------------------------------
    def on_launch(self) -> None:
        """A launch starts: a fresh identification window; the next stop re-learns."""
        if self.learning.active:
            self.end_learning(interrupted=True)
        self.ident.reset_window()
        self._due = True
        self._attempts = 0

    def identify(self, x_mm: float, slip_rad_s: float, torque_nm: float) -> ClutchFit | None:
        return self.ident.add_sample(x_mm, slip_rad_s, torque_nm)

    # -- drag ----------------------------------------------------------------------------------
    def watch_drag(
        self,
        idle: bool,
        command_mm: float,
        torque_nm: float,
        fresh: bool = True,
        slip_rad_s: float = math.nan,
    ) -> bool:
        """True when drag is detected in this step (see the module doc): `idle` with every
        input valid for `drag_settle_steps`; a step without a new ECU frame (not `fresh`)
        neither counts nor resets."""
        lp = self.params.learn
        self._idle_steps = self._idle_steps + 1 if idle else 0
        watched = (
            self._idle_steps > lp.drag_settle_steps
            and self._learned
            and not self._due
            and command_mm <= self.kiss_estimate_mm - lp.drag_gap_mm
        )
        if not watched:
            self._drag_steps = 0
            return False
        limit = lp.drag_torque_nm * max(self.noise_ratio, 1.0)
        over = math.isfinite(torque_nm) and torque_nm - self._baseline() > limit
        if fresh:
            self._drag_steps = self._drag_steps + 1 if over else 0
        creep = creeping(list(self._wheel), lp)
        if self._drag_steps >= lp.drag_steps or creep:
            self._below_drag(command_mm, torque_nm - self._baseline(), slip_rad_s)
            self.drag_active = True
            self.state = LearnState.DRAG
            self._due = True
            self._learned = False  # the next learning starts from the lowest position
            self._attempts = 0
            self._drag_steps = 0
            return True
        return False

    def _below_drag(self, command_mm: float, drag_nm: float, slip_rad_s: float) -> None:
        """The clutch drags `drag_nm` with the bearing at `command_mm`: the kiss point is below
        it by the depth the map (1)-(2) gives that torque (`drag_kiss_margin_mm` where the
        torque is not known: a creep). The estimate and the map take that at once (the clutch
        is opened now): a launch before the re-learning ends uses it."""
        p, lp = self.params, self.params.learn
        depth = lp.drag_kiss_margin_mm
        if math.isfinite(drag_nm) and drag_nm > 0.0 and math.isfinite(slip_rad_s):
            kiss, scale = self.kiss_estimate_mm, self.scale_estimate
            x = throwout_for_torque_scalar_mm(
                drag_nm, kiss, max(slip_rad_s, 0.0), p.clutch_map, 0.0, scale
            )
            depth = x - kiss
        bound = max(command_mm - depth, p.ident.lower_mm)
        if bound < self.kiss_estimate_mm:
            scale = self.scale_estimate
            self.ident.set_estimate(
                FitPrior(bound, scale, lp.relearn_kiss_std_mm, lp.relearn_scale_std)
            )
        self.kiss_used_mm = min(self.kiss_used_mm, self.kiss_estimate_mm)

    def _baseline(self) -> float:
        return self.learning.baseline_nm

    def clear_drag(self, bearing_mm: float) -> None:
        """The drag fault holds until the bearing is measured open."""
        if (
            self.drag_active
            and math.isfinite(bearing_mm)
            and bearing_mm <= self.params.open_done_mm
        ):
            self.drag_active = False

    # -- one step ------------------------------------------------------------------------------
    def standstill_events(
        self,
        inputs: TcuInputs,
        state: TcuState,
        command_mm: float,
        estimate: tuple[float, float],
        inputs_ok: bool,
        bearing_mm: float = math.nan,
    ) -> tuple[bool, bool, bool]:
        """(learn_start, learning_done, drag) of this step for the supervisor: the learning's
        step in LEARNING, the drag monitor in IDLE. `state` and `command_mm` are the last
        step's; `estimate` is this step's (clutch-torque estimate, slip); `inputs_ok`: every
        input valid and the estimator running; `bearing_mm`: the bearing's position by the
        actuator model (its command through the nominal lag, pulled towards the measurement),
        which the learning takes instead of the noisy measurement where it is known."""
        p = self.params
        torque_nm, slip = estimate
        standing = self.standing(_number(inputs.wheel_speed_rad_s), inputs.driveline_fresh)
        self.clear_drag(_number(inputs.throwout_pos_mm))
        done = False
        if state is TcuState.LEARNING:
            if inputs_ok:
                self.learning_step(
                    LearnSample(
                        inputs.engine_torque_nm,
                        inputs.engine_speed_rad_s,
                        bearing_mm if math.isfinite(bearing_mm) else inputs.throwout_pos_mm,
                        slip,
                        torque_nm,
                        inputs.wheel_speed_rad_s,
                        inputs.ecu_fresh,
                        inputs.driveline_fresh,
                    )
                )
            else:
                self.learning.stop("input")
            done = not self.learning.active
        idle = state is TcuState.IDLE
        drag = self.drag_active or self.watch_drag(
            idle and inputs_ok, command_mm, torque_nm, inputs.ecu_fresh, slip
        )
        quiet = (
            idle
            and inputs_ok
            and not inputs.launch_request
            and inputs.accel_pedal_pct < p.launch_pedal_min_pct
            and abs(_number(inputs.throwout_pos_mm) - self.park_mm()) < p.learn.park_tolerance_mm
        )
        start = quiet and self.wants_learning(
            standing,
            _number(inputs.engine_speed_rad_s),
            quiet,
            self.learn_limit_nm(inputs.brake_pedal_pct, _number(inputs.road_slope_rad)),
        )
        return start, done, drag
