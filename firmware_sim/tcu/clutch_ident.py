"""Kiss point and friction scale in the slip phase: Algorithm 1's window and slots, 2-D fit.

`ClutchIdentifier` keeps the usable slip-phase samples (finite, slip >= min_slip_rad_s, below
x_cls - xcls_margin_mm: `firmware_sim.tcu.kisspoint.select_samples`) in a sliding window of
`IdentParams.window_samples`; every `slot_samples` new samples it checks the window's
excitation (`kisspoint.check_excitation`) and runs `firmware_sim.tcu.clutch_fit.fit_clutch`
on it, warm-started from the current estimate, with the estimate the launch started from (the
standstill learning's, or the stored one) as its prior. A fit that converged (or ran out of
iterations) with a kiss-point standard deviation within `max_estimate_std_mm` updates the
estimate; otherwise the estimate stays (INSUFFICIENT_EXCITATION). Algorithm 1 as the paper
writes it (the kiss point alone) is `firmware_sim.tcu.kisspoint`, which the paper's evaluation
uses.
"""

from __future__ import annotations

import dataclasses
from collections import deque

import numpy as np

from firmware_sim._checks import is_finite_number
from firmware_sim.tcu.clutch_fit import ClutchFit, ClutchFitParams, FitPrior, fit_clutch
from firmware_sim.tcu.clutch_map import ClutchMapParams
from firmware_sim.tcu.kisspoint import IdentParams, check_excitation, select_samples
from firmware_sim.values import IdentStatus

__all__ = ["ClutchIdentifier"]


class ClutchIdentifier:
    """Sliding window of slip-phase samples, one 2-D fit per slot (see the module doc)."""

    def __init__(
        self,
        params: IdentParams,
        fit: ClutchFitParams,
        clutch: ClutchMapParams,
        prior: FitPrior,
    ) -> None:
        self.params = params
        self.fit_params = fit
        self.clutch = clutch
        self.prior = prior
        self.kiss_mm = prior.kiss_mm
        self.scale = prior.scale
        self.kiss_std_mm = prior.kiss_std_mm
        self.scale_std = prior.scale_std
        n = params.window_samples
        self._x: deque[float] = deque(maxlen=n)
        self._slip: deque[float] = deque(maxlen=n)
        self._torque: deque[float] = deque(maxlen=n)
        self._since_run = 0

    @property
    def window_size(self) -> int:
        return len(self._x)

    def set_estimate(self, prior: FitPrior) -> None:
        """A new estimate from elsewhere (the standstill learning): it is also the prior of
        the fits to come."""
        self.prior = prior
        self.kiss_mm, self.scale = prior.kiss_mm, prior.scale
        self.kiss_std_mm, self.scale_std = prior.kiss_std_mm, prior.scale_std

    def reset_window(self) -> None:
        """A new engagement: empty window; the estimate so far is the prior of its fits."""
        self._x.clear()
        self._slip.clear()
        self._torque.clear()
        self._since_run = 0
        self.prior = dataclasses.replace(self.prior, kiss_mm=self.kiss_mm, scale=self.scale)

    def add_sample(self, x_mm: float, slip_rad_s: float, torque_hat_nm: float) -> ClutchFit | None:
        """Add one sample; the fit's result when this sample completes a slot."""
        p = self.params
        if not (
            is_finite_number(x_mm)
            and is_finite_number(slip_rad_s)
            and is_finite_number(torque_hat_nm)
            and slip_rad_s >= p.min_slip_rad_s
        ):
            return None
        self._x.append(float(x_mm))
        self._slip.append(float(slip_rad_s))
        self._torque.append(float(torque_hat_nm))
        self._since_run += 1
        if self._since_run < p.slot_samples:
            return None
        self._since_run = 0
        return self._run()

    def _run(self) -> ClutchFit:
        p = self.params
        n = len(self._x)
        x = np.fromiter(self._x, float, n)
        slip = np.fromiter(self._slip, float, n)
        torque = np.fromiter(self._torque, float, n)
        window = select_samples(x, slip, torque, p, self.clutch)
        reason = check_excitation(window, p)
        if reason is not None:
            return ClutchFit(
                self.kiss_mm,
                self.scale,
                IdentStatus.INSUFFICIENT_EXCITATION,
                0,
                float("nan"),
                self.kiss_std_mm,
                self.scale_std,
                window.n,
                False,
                reason,
            )
        fit = fit_clutch(
            window.x_mm,
            window.slip_rad_s,
            window.torque_hat_nm,
            (self.kiss_mm, self.scale),
            self.clutch,
            self.fit_params,
            self.prior,
        )
        if fit.status.updates_estimate and fit.kiss_std_mm <= p.max_estimate_std_mm:
            self.kiss_mm, self.scale = fit.kiss_mm, fit.scale
            self.kiss_std_mm, self.scale_std = fit.kiss_std_mm, fit.scale_std
            return fit
        return dataclasses.replace(
            fit,
            kiss_mm=self.kiss_mm,
            scale=self.scale,
            status=IdentStatus.INSUFFICIENT_EXCITATION,
            message=f"kiss std {fit.kiss_std_mm:.3g} mm > {p.max_estimate_std_mm}: kept",
        )
