"""What `hil reproduce` computes: the paper's identification figures and the run configuration.

`PAPER_FIGURES` holds what section 5 states about Figs. 1-3 (noise setting, iterations to
converge from the worst-case start); `ReproduceConfig` every knob of a reproduction, with one
seed for every number (how it is split: `hil.paper.batches`).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from firmware_sim.tcu.clutch_map import ClutchMapParams
from firmware_sim.tcu.kisspoint import IdentParams
from hil.paper.algorithm1 import Algorithm1Params
from hil.paper.identdata import PAPER_NOISE_SETTINGS, NoiseSetting

__all__ = ["PAPER_FIGURES", "PaperFigure", "ReproduceConfig"]


@dataclass(frozen=True)
class PaperFigure:
    """One of the paper's identification figures and what section 5 says about it.

    number: figure number; setting: its noise setting; iterations: "convergence in N
    iterations" from the worst-case initial value; caption: the paper's caption.
    """

    number: int
    setting: NoiseSetting
    iterations: int
    caption: str


PAPER_FIGURES: tuple[PaperFigure, ...] = (
    PaperFigure(1, PAPER_NOISE_SETTINGS[0], 6, "Estimation of the kiss-point during iterations"),
    PaperFigure(
        2, PAPER_NOISE_SETTINGS[1], 6, "Estimation of the kiss-point during different engagements"
    ),
    PaperFigure(
        3,
        PAPER_NOISE_SETTINGS[2],
        8,
        "Estimation of the kiss-point during different engagements in real scale",
    ),
)


def _check_range(name: str, value: tuple[float, float]) -> None:
    if not (
        len(value) == 2
        and all(isinstance(v, int | float) and math.isfinite(v) for v in value)
        and value[0] <= value[1]
    ):
        raise ValueError(
            f"{name} must be a finite (low, high) pair with low <= high, got {value!r}"
        )


@dataclass(frozen=True)
class ReproduceConfig:
    """What `reproduce` computes.

    trials: seeded slip phases per noise setting in the batch (each identified from both bounds).
    seed: the one seed (`hil.paper.batches` documents how it is split).
    sequences: seeded engagement sequences per noise setting.
    engagements: launches per sequence.
    samples: slip-phase samples per engagement (10 ms apart) [-].
    kiss_range_mm: range of the true kiss-point drawn per trial / per sequence [mm].
    ramp_end_range_mm: range of the end of the throwout ramp drawn per engagement [mm]; below
        l_up, a start at l_up sees no sample beyond it (a flat objective).
    drift_mm_per_engagement: change of the true kiss-point from one engagement to the next [mm].
    tolerance_mm: an estimate further than this from the truth is a failure [mm].
    figure_engagements: batch engagements overlaid in Fig. 1.
    scenario: closed-loop scenario for Figs. 5, 6; skip_closed_loop: do not run it.
    ident: identification parameters (bounds, window, slot, tolerances) of every method.
    algorithm1: the choices Algorithm 1 as written leaves open (`hil.paper.algorithm1`).
    clutch: clutch map of the identification model (and of the data generator).
    """

    trials: int = 50
    seed: int = 2019
    sequences: int = 10
    engagements: int = 12
    samples: int = 150
    kiss_range_mm: tuple[float, float] = (3.7, 4.7)
    ramp_end_range_mm: tuple[float, float] = (5.8, 6.5)
    drift_mm_per_engagement: float = 0.0
    tolerance_mm: float = 0.05
    figure_engagements: int = 5
    scenario: str = "launch_flat"
    skip_closed_loop: bool = False
    ident: IdentParams = dataclasses.field(default_factory=IdentParams)
    algorithm1: Algorithm1Params = dataclasses.field(default_factory=Algorithm1Params)
    clutch: ClutchMapParams = dataclasses.field(default_factory=ClutchMapParams)

    def __post_init__(self) -> None:
        for name, minimum in (
            ("trials", 1),
            ("sequences", 1),
            ("engagements", 1),
            ("samples", 2),
            ("figure_engagements", 1),
        ):
            value = getattr(self, name)
            if not (isinstance(value, int) and not isinstance(value, bool) and value >= minimum):
                raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
        if not (isinstance(self.seed, int) and self.seed >= 0):
            raise ValueError(f"seed must be a non-negative integer, got {self.seed!r}")
        _check_range("kiss_range_mm", self.kiss_range_mm)
        _check_range("ramp_end_range_mm", self.ramp_end_range_mm)
        if not (math.isfinite(self.tolerance_mm) and self.tolerance_mm > 0.0):
            raise ValueError(f"tolerance_mm must be positive, got {self.tolerance_mm!r}")
        if not math.isfinite(self.drift_mm_per_engagement):
            raise ValueError(
                f"drift_mm_per_engagement must be finite, got {self.drift_mm_per_engagement!r}"
            )
        lo, up = self.ident.lower_mm, self.ident.upper_mm
        kiss_last = self.kiss_range_mm[1] + max(0.0, self.drift_mm_per_engagement) * (
            self.engagements - 1
        )
        kiss_first = self.kiss_range_mm[0] + min(0.0, self.drift_mm_per_engagement) * (
            self.engagements - 1
        )
        if not (lo <= kiss_first and kiss_last <= up):
            raise ValueError(
                f"the true kiss-point ({kiss_first:.3f}..{kiss_last:.3f} mm with the drift) must "
                f"stay inside the identification bounds [{lo}, {up}] mm"
            )

    @property
    def starts_mm(self) -> tuple[float, float]:
        """The worst-case initial values: the bounds l_lo, l_up of (17) [mm]."""
        return (self.ident.lower_mm, self.ident.upper_mm)
