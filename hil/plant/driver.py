"""Driver model: accelerator and brake pedal profiles for one or repeated launches."""

from __future__ import annotations

from dataclasses import dataclass

from firmware_sim._frozen import quick_init
from hil.plant.params import DriverParams
from hil.protocol.values import DriverPhase  # the DBC's value table (HIL_TruthVehicle.DriverPhase)

__all__ = ["DriverCommand", "DriverModel", "DriverPhase"]


# The members as module constants: an enum member read through its class costs ten times a
# global's on Python 3.11, and the plant asks the driver at every 1 ms step.
_WAIT, _LAUNCH, _BRAKE, _STANDSTILL = (
    DriverPhase.WAIT,
    DriverPhase.LAUNCH,
    DriverPhase.BRAKE,
    DriverPhase.STANDSTILL,
)


@quick_init
@dataclass(frozen=True)
class DriverCommand:
    accel_pedal_pct: float
    brake_pedal_pct: float
    launch_request: bool
    phase: DriverPhase
    launch_index: int
    """0-based index of the current (or last) launch; -1 before the first."""


class DriverModel:
    """Pedal profiles as a function of time and of whether the wheels stand still.

    ``update(t, wheel_held)`` is idempotent for a given time: calling it twice at the same
    instant gives the same command (the plant asks at each 1 ms step and at each sample).
    """

    def __init__(self, params: DriverParams) -> None:
        self._p = params
        self.phase = _WAIT
        self.launch_index = -1
        self._t_phase = 0.0
        self._brake_from = params.brake_hold_pct
        # what `brake_pedal_pct` reads at every step, read from the parameters once
        self._launch_time_s = params.launch_time_s
        self._brake_hold_pct = params.brake_hold_pct
        self._brake_release_s = params.brake_release_s
        self._last_launch = params.n_launches - 1

    def _start_launch(self, t: float, brake_from: float) -> None:
        self.phase = _LAUNCH
        self.launch_index += 1
        self._t_phase = t
        self._brake_from = brake_from

    def _transition(self, t: float, wheel_held: bool) -> None:
        p = self._p
        if self.phase is _WAIT and t >= p.launch_time_s:
            self._start_launch(p.launch_time_s, p.brake_hold_pct)
        if (
            self.phase is _LAUNCH
            and self.launch_index < p.n_launches - 1
            and t - self._t_phase >= p.drive_s
        ):
            self.phase, self._t_phase = _BRAKE, t
        if self.phase is _BRAKE and wheel_held and t - self._t_phase >= p.brake_apply_s:
            self.phase, self._t_phase = _STANDSTILL, t
        if self.phase is _STANDSTILL and t - self._t_phase >= p.standstill_s:
            self._start_launch(t, p.stop_brake_pct)

    def _pedals(self, t: float) -> tuple[float, float]:
        p = self._p
        tau = t - self._t_phase
        if self.phase is _WAIT:
            accel, brake = 0.0, p.brake_hold_pct
        elif self.phase is _LAUNCH:
            accel = p.accel_pedal_pct * (min(1.0, tau / p.accel_ramp_s) if p.accel_ramp_s else 1.0)
            release = max(0.0, 1.0 - tau / p.brake_release_s) if p.brake_release_s else 0.0
            brake = self._brake_from * release
        elif self.phase is _BRAKE:
            accel = 0.0
            brake = p.stop_brake_pct * (min(1.0, tau / p.brake_apply_s) if p.brake_apply_s else 1.0)
        else:
            accel, brake = 0.0, p.stop_brake_pct
        return accel, brake

    def update(self, t: float, wheel_held: bool) -> DriverCommand:
        phase = self.phase
        if not (
            (phase is _WAIT and t < self._launch_time_s)
            or (phase is _LAUNCH and self.launch_index >= self._last_launch)
        ):  # else no transition can happen (see `brake_pedal_pct`)
            self._transition(t, wheel_held)
        accel, brake = self._pedals(t)
        phase = self.phase
        # positional: accel_pedal_pct, brake_pedal_pct, launch_request, phase, launch_index
        return DriverCommand(accel, brake, phase is _LAUNCH, phase, self.launch_index)

    def steady_brake_pct(self, t0: float, t1: float) -> float | None:
        """`brake_pedal_pct` at every time in [t0, t1] if it is one value there and no
        transition can happen whatever the wheels do (else None): waiting before the launch
        time, or in the last launch with the brake released (it stays released)."""
        phase = self.phase
        if phase is _WAIT and t1 < self._launch_time_s:
            return self._brake_hold_pct
        if phase is _LAUNCH and self.launch_index >= self._last_launch:
            brake_release_s = self._brake_release_s
            if not brake_release_s or 1.0 - (t0 - self._t_phase) / brake_release_s <= 0.0:
                return self._brake_from * 0.0
        return None

    def brake_pedal_pct(self, t: float, wheel_held: bool) -> float:
        """The brake pedal of `update` alone (the plant's 1 ms steps need only the brake).

        Waiting before the launch time and during the last launch no transition can happen:
        there it is `_pedals`'s brake directly (the same operations), else `_transition` and
        `_pedals`.
        """
        phase = self.phase
        if phase is _WAIT and t < self._launch_time_s:
            return self._brake_hold_pct
        if phase is _LAUNCH and self.launch_index >= self._last_launch:
            brake_release_s = self._brake_release_s
            if not brake_release_s:
                return self._brake_from * 0.0
            release = 1.0 - (t - self._t_phase) / brake_release_s
            return self._brake_from * (release if release > 0.0 else 0.0)  # max(0.0, release)
        self._transition(t, wheel_held)
        return self._pedals(t)[1]
