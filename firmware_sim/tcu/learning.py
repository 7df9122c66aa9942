"""Touch-point adaptation at standstill: the kiss point and the friction scale before the grip.

The paper identifies the kiss point only in the slip phase of a launch, so the first grip of
every launch is made on a kiss point nobody has checked. A production AMT learns its touch point
while the car stands (docs/paper-deviations.md). Here, with first gear engaged (the plant has
no neutral), learning runs while the wheel is held (the brake, or the rolling resistance alone
with a torque kept below its breakaway), the engine at idle:

1. HOLD: the bearing waits at its start position (below every kiss point the identification
   allows, or a margin below the last learned one) for `hold_steps`;
2. APPROACH: it moves towards engagement at `approach_rate_mm_s` until the clutch-torque
   estimate (the TCU's Kalman filter on (4), less the baseline of HOLD) shows contact (back
   to APPROACH if the torque falls below half of it for 2 x `contact_steps`: noise); at the
   contact it backs off `contact_backoff_mm` (the approach ran on while the contact was being
   seen) and sweeps from there;
3. SWEEP: it moves on at `sweep_rate_mm_s` until the estimate reaches the learning torque
   (`target_torque_nm`, less where the brake holds less: `torque_limit_nm`), the time is up
   (`max_time_s`), the engine falls towards `engine_speed_min_frac` of idle, the wheel creeps,
   or no contact was found by `sweep_beyond_upper_mm` past the upper bound;
4. the fit (`finish`): the engine side (4) gives the clutch torque of every frame, averaged over
   windows of `window_samples` frames (the mean of (4) over a window needs only the speeds at
   its ends: the derivative's noise falls with the window), the baseline (the mean over the
   frames before contact) removed; `firmware_sim.tcu.clutch_fit` fits the kiss point and the
   friction scale to it with the windowed model, the last estimate as its prior. The bearing's
   position of a sample is the TCU's actuator model's (`firmware_sim.tcu.clutch_dynamics`), not
   the noisy measurement.

The idle controller of the ECU raises the engine torque against the clutch's drag, so
`EngineTorqueActual` carries the clutch torque; the TCU never reads the plant's truth. Pure
logic: the app calls `start`, then `step` once per 10 ms, then `finish`.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field, replace

import numpy as np

from firmware_sim._checks import require_ranges, with_ranges
from firmware_sim.tcu.clutch_fit import ClutchFit, ClutchFitParams, FitPrior, fit_clutch
from firmware_sim.tcu.clutch_map import ClutchMapParams
from firmware_sim.tcu.driveline_model import GRAVITY_M_S2
from firmware_sim.values import IdentStatus

__all__ = ["LearnParams", "LearnPhase", "LearnSample", "StandstillLearning", "creeping"]


class LearnPhase(enum.Enum):
    HOLD = "hold"
    APPROACH = "approach"
    SWEEP = "sweep"
    RELEASE = "release"
    DONE = "done"


@with_ranges(
    {
        "park_below_lower_mm": (0.0, 5.0),
        "relearn_margin_mm": (0.1, 5.0),
        "hold_steps": (2, 200),
        "approach_rate_mm_s": (0.1, 50.0),
        "sweep_rate_mm_s": (0.05, 20.0),
        "contact_torque_nm": (0.1, 50.0),
        "contact_noise_factor": (0.0, 20.0),
        "contact_steps": (1, 100),
        "contact_margin_mm": (0.0, 5.0),
        "contact_backoff_mm": (0.0, 5.0),
        "target_torque_nm": (0.5, 100.0),
        "max_torque_nm": (0.5, 100.0),
        "brake_torque_nm_per_pct": (0.0, 10_000.0),
        "hold_margin": (0.05, 1.0),
        "min_limit_nm": (0.0, 100.0),
        "max_time_s": (0.1, 10.0),
        "release_steps": (1, 100),
        "engine_speed_min_frac": (0.5, 1.0),
        "standstill_steps": (1, 1000),
        "idle_band_frac": (0.001, 0.5),
        "idle_settle_steps": (0, 1000),
        "settle_steps": (0, 10_000),
        "park_tolerance_mm": (0.01, 5.0),
        "window_samples": (1, 100),
        "baseline_frames_min": (0, 1000),
        "min_contact_points": (1, 1000),
        "sweep_beyond_upper_mm": (0.0, 5.0),
        "stored_kiss_std_mm": (1e-3, 10.0),
        "stored_scale_std": (1e-3, 10.0),
        "relearn_kiss_std_mm": (1e-3, 10.0),
        "relearn_scale_std": (1e-3, 10.0),
        "max_kiss_std_mm": (1e-4, 10.0),
        "drag_torque_nm": (0.1, 100.0),
        "drag_steps": (1, 1000),
        "drag_settle_steps": (0, 1000),
        "drag_kiss_margin_mm": (0.0, 5.0),
        "drag_gap_mm": (0.0, 5.0),
        "creep_speed_rad_s": (0.0, 10.0),
        "creep_steps": (3, 1000),
        "creep_t_min": (0.0, 100.0),
        "max_attempts": (1, 100),
    }
)
@dataclass(frozen=True)
class LearnParams:
    """Parameters of the standstill learning and of the drag monitor (``[tcu.learn]``).

    Positions and moves: park_below_lower_mm (before the first learning the bearing parks this
    far below the identification's lower bound, never at an unverified guess); relearn_margin_mm
    (a re-learning starts this far below the last learned kiss point); hold_steps;
    approach_rate_mm_s, sweep_rate_mm_s; sweep_beyond_upper_mm.
    Torques: contact_torque_nm (the estimate's mean over contact_steps above the baseline:
    contact; or above contact_noise_factor x the estimate's standard deviation in HOLD, if more; the learning torque too, over the same steps; the fit starts contact_margin_mm
    below the first window in contact);
    target_torque_nm (the learning's torque), max_torque_nm (a hard stop on any estimate);
    torque_limit_nm takes hold_margin of what the brake and the road hold at the clutch
    (brake_torque_nm_per_pct per % of pedal at the wheels, the nominal vehicle's rolling and
    grade torque), so that the held wheel never breaks away; no learning where that is below
    min_limit_nm (no brake: the approach's overshoot past the contact, about 9 Nm at 5 mm/s,
    would break the wheel away; the launch then runs on the stored kiss point).
    Time and engine: max_time_s, of which the last release_steps are kept for the release
    (the bearing back to its start position, so the clutch is open when LEARNING ends); the
    sweep ends below engine_speed_min_frac x idle.
    standstill_steps: steps with the wheel standing before a learning starts, and not before
    settle_steps after the TCU's start (the estimator's first transient), with the engine
    within idle_band_frac of its idle speed (settled after the stop) and idle_settle_steps in IDLE
    with every input valid (the estimator settled after a fault: its baseline is the learning's);
    park_tolerance_mm: and the bearing measured this close to its start position.
    Fit: window_samples (frames per mean of (4)); min_contact_points (windows above the
    contact torque); the prior of a stored kiss point (stored_kiss_std_mm, stored_scale_std)
    or of the last learning (relearn_kiss_std_mm, relearn_scale_std); max_kiss_std_mm (a fit
    less certain is not taken).
    Drag (idle, not learning, the bearing commanded at least drag_gap_mm below the estimate):
    the estimate above drag_torque_nm for drag_steps (after drag_settle_steps in IDLE with every
    input valid: the estimator's transient after a fault; the kiss point is then taken to be
    drag_kiss_margin_mm below the bearing, until the re-learning), or the wheel creeping (`creeping`: the
    mean of its last creep_steps new readings above creep_speed_rad_s and creep_t_min times
    their standard error).
    max_attempts: learnings tried at one stop while they fail (a fault, lost frames).
    """

    park_below_lower_mm: float = 0.3
    relearn_margin_mm: float = 0.8
    hold_steps: int = 10
    approach_rate_mm_s: float = 5.0
    sweep_rate_mm_s: float = 1.0
    contact_torque_nm: float = 2.0
    contact_noise_factor: float = 2.5
    contact_steps: int = 10
    contact_margin_mm: float = 0.3
    contact_backoff_mm: float = 0.3
    target_torque_nm: float = 25.0
    max_torque_nm: float = 28.0
    brake_torque_nm_per_pct: float = 40.0
    hold_margin: float = 0.5
    min_limit_nm: float = 10.0
    max_time_s: float = 1.15
    release_steps: int = 6
    engine_speed_min_frac: float = 0.94
    standstill_steps: int = 10
    idle_band_frac: float = 0.02
    idle_settle_steps: int = 20
    settle_steps: int = 30
    park_tolerance_mm: float = 0.15
    window_samples: int = 25
    baseline_frames_min: int = 20
    min_contact_points: int = 3
    sweep_beyond_upper_mm: float = 0.8
    stored_kiss_std_mm: float = 1.0
    stored_scale_std: float = 0.25
    relearn_kiss_std_mm: float = 0.5
    relearn_scale_std: float = 0.1
    max_kiss_std_mm: float = 0.05
    drag_torque_nm: float = 3.0
    drag_steps: int = 5
    drag_settle_steps: int = 10
    drag_kiss_margin_mm: float = 0.4
    drag_gap_mm: float = 0.2
    creep_speed_rad_s: float = 0.05
    creep_steps: int = 20
    creep_t_min: float = 6.0
    max_attempts: int = 3
    fit: ClutchFitParams = field(default_factory=ClutchFitParams)

    def __post_init__(self) -> None:
        require_ranges(self, qualified=False)


@dataclass(frozen=True)
class LearnSample:
    """What the learning takes of one step: the ECU's torque (applied over the coming frame),
    the measured engine speed, bearing position and slip, and the Kalman filter's estimate."""

    engine_torque_nm: float
    engine_speed_rad_s: float
    throwout_mm: float
    slip_rad_s: float
    torque_estimate_nm: float
    wheel_speed_rad_s: float
    ecu_fresh: bool = True
    """A new ECU frame came for this step (else its torque and speed are the last ones)."""
    driveline_fresh: bool = True
    """A new driveline frame came (else the bearing position and slip are the last ones)."""


@dataclass(frozen=True)
class _Engine:
    """The nominal engine side (4) and the step."""

    inertia_kg_m2: float
    damping_nm_s_rad: float
    dt_s: float
    idle_speed_rad_s: float


class StandstillLearning:
    """One learning at a time: `start`, `step` per 10 ms (the bearing command), `finish`."""

    def __init__(
        self, params: LearnParams, clutch: ClutchMapParams, engine: _Engine, fit: ClutchFitParams
    ) -> None:
        self.params = params
        self._fit = fit
        self._clutch = clutch
        self._engine = engine
        self.phase = LearnPhase.DONE
        self._samples: list[LearnSample] = []
        self._x_cmd = 0.0
        self._start_mm = 0.0
        self._released = 0
        self._hold_steps = params.hold_steps
        self._release_from_mm = 0.0
        self._limit_nm = params.target_torque_nm
        self._steps = 0
        self._base = 0.0
        self._contact_nm = params.contact_torque_nm
        self._lost = 0  # SWEEP steps since the bearing passed the contact position again
        self._contact_mm = 0.0  # the command where the contact was seen
        self.baseline_nm = 0.0
        """The torque estimate with the clutch open at the last learning's start [Nm]."""
        self.end_reason = ""

    @classmethod
    def for_engine(
        cls,
        params: LearnParams,
        clutch: ClutchMapParams,
        fit: ClutchFitParams,
        inertia_kg_m2: float,
        damping_nm_s_rad: float,
        dt_s: float,
        idle_speed_rad_s: float,
    ) -> StandstillLearning:
        engine = _Engine(inertia_kg_m2, damping_nm_s_rad, dt_s, idle_speed_rad_s)
        return cls(params, clutch, engine, fit)

    @property
    def active(self) -> bool:
        return self.phase is not LearnPhase.DONE

    @property
    def releasing(self) -> bool:
        return self.phase is LearnPhase.RELEASE

    @property
    def command_mm(self) -> float:
        return self._x_cmd

    def torque_limit_nm(
        self,
        brake_pct: float,
        slope_rad: float,
        mass_kg: float,
        wheel_radius_m: float,
        rolling: float,
        ratio: float,
    ) -> float:
        """The learning's torque at the clutch: the target, or less where the brake and the road
        hold less (hold_margin of it, so that the held wheel never breaks away)."""
        p = self.params
        weight = mass_kg * GRAVITY_M_S2 * wheel_radius_m
        hold = max(brake_pct, 0.0) * p.brake_torque_nm_per_pct + weight * (
            math.sin(slope_rad) + rolling * math.cos(slope_rad)
        )
        return min(p.target_torque_nm, p.hold_margin * max(hold, 0.0) / ratio)

    def start(self, start_mm: float, limit_nm: float, expected_kiss_mm: float = math.inf) -> None:
        """A learning from `start_mm` with the learning torque `limit_nm`. HOLD lasts
        `hold_steps`, longer where the approach to `expected_kiss_mm` would take fewer than
        `baseline_frames_min` frames: the fit's baseline needs frames before contact (after a
        drag the kiss point is just above the start)."""
        p, e = self.params, self._engine
        approach = (expected_kiss_mm - start_mm) / (p.approach_rate_mm_s * e.dt_s)
        short = p.baseline_frames_min - max(approach, 0.0) if math.isfinite(approach) else 0.0
        self._hold_steps = p.hold_steps + max(math.ceil(short), 0)
        self.phase = LearnPhase.HOLD
        self._samples = []
        self._x_cmd = self._start_mm = start_mm
        self._limit_nm = limit_nm
        self._steps = 0
        self._base = 0.0
        self.end_reason = ""

    def _end(self, reason: str) -> None:
        """The sweep is over: the bearing goes back to the start (RELEASE, a ramp over
        release_steps: a step would drop the torque faster than the estimator follows, and
        flare the engine), then DONE."""
        self.phase = LearnPhase.RELEASE
        self.end_reason = reason
        self._released = 0
        self._release_from_mm = self._x_cmd
        self._x_cmd = self._release_command()

    def _release_command(self) -> float:
        left = max(1.0 - (self._released + 1) / self.params.release_steps, 0.0)
        return self._start_mm + left * (self._release_from_mm - self._start_mm)

    def step(self, sample: LearnSample) -> float:
        """Take this step's sample; the bearing command of the step (the learning may end)."""
        p, e = self.params, self._engine
        if self.phase is LearnPhase.RELEASE:
            self._released += 1
            self._x_cmd = self._release_command()
            if self._released >= p.release_steps or sample.throwout_mm <= self._start_mm:
                self.phase = LearnPhase.DONE
            return self._x_cmd
        self._samples.append(sample)
        self._steps += 1
        torque = sample.torque_estimate_nm - self._base
        recent = [s.torque_estimate_nm for s in self._samples[-p.contact_steps :]]
        mean_recent = sum(recent) / len(recent) - self._base
        if self.phase is LearnPhase.HOLD:
            if self._steps >= self._hold_steps:
                hold = np.array(
                    [s.torque_estimate_nm for s in self._samples[self._hold_steps // 3 :]]
                )
                self._base = float(np.mean(hold))
                self.baseline_nm = self._base
                # contact: above the estimate's own noise at rest (lost frames make it larger)
                self._contact_nm = max(
                    p.contact_torque_nm, p.contact_noise_factor * float(np.std(hold, ddof=1))
                )
                self.phase = LearnPhase.APPROACH
            return self._x_cmd
        creep = [v.wheel_speed_rad_s for v in self._samples if v.driveline_fresh]
        if (self._steps + p.release_steps + 1) * e.dt_s >= p.max_time_s:
            self._end("time")
        elif torque >= p.max_torque_nm or (
            self.phase is LearnPhase.SWEEP and mean_recent >= self._limit_nm
        ):
            self._end("torque")
        elif sample.engine_speed_rad_s < p.engine_speed_min_frac * e.idle_speed_rad_s:
            self._end("engine speed")
        elif creeping(creep[-p.creep_steps :], p):
            self._end("wheel creeping")
        elif self._x_cmd >= self._fit.kiss_upper_mm + p.sweep_beyond_upper_mm:
            self._end("no contact")
        if self.phase is LearnPhase.RELEASE:
            return self._x_cmd
        contact = min(self._contact_nm, self._limit_nm)
        if self.phase is LearnPhase.APPROACH and mean_recent >= contact:
            self.phase = LearnPhase.SWEEP
            self._lost = 0
            # the contact was seen late (the mean over contact_steps): back off by what the
            # approach ran meanwhile, and sweep through the onset slowly
            self._contact_mm = self._x_cmd
            self._x_cmd = max(self._x_cmd - p.contact_backoff_mm, self._start_mm)
            return self._x_cmd
        elif self.phase is LearnPhase.SWEEP and self._x_cmd > self._contact_mm:
            # a contact that does not grow was the estimate's noise: approach on (the mean of
            # the 2 x contact_steps steps since the bearing passed the contact again)
            self._lost += 1
            n = 2 * p.contact_steps
            if self._lost >= n:
                late = sum(v.torque_estimate_nm for v in self._samples[-n:]) / n - self._base
                if late < 0.5 * contact:
                    self.phase = LearnPhase.APPROACH
        rate = p.approach_rate_mm_s if self.phase is LearnPhase.APPROACH else p.sweep_rate_mm_s
        self._x_cmd += rate * e.dt_s
        return self._x_cmd

    def stop(self, reason: str) -> None:
        """End the learning now (a launch request, a fault): no release."""
        if self.phase not in (LearnPhase.DONE, LearnPhase.RELEASE):
            self.end_reason = reason
        self.phase = LearnPhase.DONE

    def finish(self, start: tuple[float, float], prior: FitPrior) -> ClutchFit | None:
        """The fit of the samples taken (None: too few to fit)."""
        p, e = self.params, self._engine
        n_win = p.window_samples
        s = self._samples
        if len(s) < n_win + 2:
            return None
        ecu = np.array([v.ecu_fresh for v in s])
        driveline = np.array([v.driveline_fresh for v in s])
        if 2 * min(np.count_nonzero(ecu), np.count_nonzero(driveline)) < len(s):
            return None  # more than half of the frames lost: nothing to fit
        te = _bridged([v.engine_torque_nm for v in s], ecu)
        we = _bridged([v.engine_speed_rad_s for v in s], ecu)
        xm = _bridged([v.throwout_mm for v in s], driveline)
        slip = _bridged([v.slip_rad_s for v in s], driveline)
        if not (np.isfinite(te).all() and np.isfinite(we).all() and np.isfinite(xm).all()):
            return None
        # frames j = [t_j, t_j+1]: (4) averaged over the frame (torque applied, mean speed)
        x_f = 0.5 * (xm[1:] + xm[:-1])
        slip_f = 0.5 * (slip[1:] + slip[:-1])
        mean = np.full(n_win, 1.0 / n_win)
        te_w = np.convolve(te[:-1], mean, mode="valid")
        we_w = np.convolve(0.5 * (we[1:] + we[:-1]), mean, mode="valid")
        dw_w = (we[n_win:] - we[:-n_win]) / (n_win * e.dt_s)
        torque_w = te_w - e.damping_nm_s_rad * we_w - e.inertia_kg_m2 * dw_w
        frame_t = (
            te[:-1]
            - e.damping_nm_s_rad * 0.5 * (we[1:] + we[:-1])
            - e.inertia_kg_m2 * (np.diff(we) / e.dt_s)
        )
        fit = None
        base = float(np.mean(frame_t[: self._hold_steps - 1]))
        # the first start: where the windowed torque first shows contact, less a margin
        touched = np.flatnonzero(torque_w - base > p.contact_torque_nm)
        if touched.size:
            start = (float(x_f[touched[0] + n_win // 2]) - p.contact_margin_mm, start[1])
        for _ in range(2):  # the baseline: the frames before contact (of the fit before)
            fit = fit_clutch(
                x_f, slip_f, torque_w - base, start, self._clutch, self._fit, prior, window=n_win
            )
            start = (fit.kiss_mm, fit.scale)
            before = x_f < fit.kiss_mm - 0.05
            if np.count_nonzero(before) >= p.hold_steps:
                base = float(np.mean(frame_t[before]))
        assert fit is not None
        contact = int(np.count_nonzero(torque_w - base > p.contact_torque_nm))
        if contact < p.min_contact_points:
            return replace(
                fit,
                status=IdentStatus.INSUFFICIENT_EXCITATION,
                kiss_std_mm=math.inf,
                scale_std=math.inf,
                message=f"{contact} windows in contact < min_contact_points={p.min_contact_points}",
            )
        if fit.kiss_std_mm > p.max_kiss_std_mm:
            return replace(
                fit,
                status=IdentStatus.INSUFFICIENT_EXCITATION,
                message=f"kiss std {fit.kiss_std_mm:.3g} mm > {p.max_kiss_std_mm}",
            )
        return fit


def _bridged(values: list[float], fresh: np.ndarray) -> np.ndarray:
    """The samples of new frames, a lost frame's linearly interpolated between its neighbours
    (a held value is no measurement: it would put a step into the speed's derivative)."""
    v = np.asarray(values, dtype=float)
    ok = fresh & np.isfinite(v)
    if ok.all() or not ok.any():
        return v
    k = np.arange(len(v))
    return np.interp(k, k[ok], v[ok])


def creeping(speeds_rad_s: list[float], params: LearnParams) -> bool:
    """The held wheel creeps forward: `creep_steps` new readings whose mean is above
    `creep_speed_rad_s` and above `creep_t_min` standard errors of it (the sensor's noise alone,
    at any level, does not make a creep)."""
    n = params.creep_steps
    v = np.asarray(speeds_rad_s[-n:], dtype=float)
    if v.size < n or not np.isfinite(v).all():
        return False
    mean = float(np.mean(v))
    return mean > params.creep_speed_rad_s and mean > params.creep_t_min * float(
        np.std(v, ddof=1)
    ) / math.sqrt(n)
