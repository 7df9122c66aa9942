"""The cells of a matrix: every group's scenarios x seeds x sweep values, each with a stable id.

A cell's id is readable (group, scenario, seed) and ends in a hash of everything that makes
its run (scenario, faults, seed, overrides, clock): a cell of a changed matrix gets a new id
and folder, so a resumed campaign never takes a result of another cell for its own.
"""

from __future__ import annotations

import hashlib
import json
import sys
from dataclasses import dataclass, field, replace
from typing import Any

from hil.campaign.checks import CheckSpec
from hil.campaign.errors import MatrixError
from hil.campaign.matrix import Group, Matrix, Sweep

#: Fault kinds that act on a node process: their cells run as three processes in lockstep.
PROCESS_FAULTS = frozenset({"kill", "restart", "error_frames"})


@dataclass(frozen=True)
class Cell:
    id: str
    group: str
    scenario: str
    faults: tuple[str, ...]
    seed: int
    overrides: dict[str, Any] = field(default_factory=dict)
    clock: str = "sim"  # sim | lockstep | realtime
    timeout_s: float = 180.0
    checks: tuple[CheckSpec, ...] = ()
    sweep: str = ""  # the sweep's point, e.g. "vehicle.mass_kg x0.8" (derived: not in the spec)
    bus: tuple[str, ...] = ()  # the run's bus options (`Group.bus`): where it runs, not the spec

    @property
    def fault_label(self) -> str:
        return " + ".join(self.faults) if self.faults else "none"

    def spec(self) -> dict[str, Any]:
        """What makes the cell's run (its id's hash and the resume check compare this)."""
        return {
            "scenario": self.scenario,
            "faults": list(self.faults),
            "seed": self.seed,
            "overrides": dict(sorted(self.overrides.items())),
            "clock": self.clock,
        }

    def argv(self, out_dir: str, *, figures: bool) -> list[str]:
        """The run's command line: `hil sim`, or `hil run` with the cell's clock; `figures`:
        the run's figures (PNG), else ``--no-figures``."""
        cmd = [sys.executable, "-m", "hil"]
        if self.clock == "sim":
            cmd += ["sim", self.scenario]
        else:
            # hil sim's run id (the seed's low 16 bits): a lockstep cell sends hil sim's frames
            cmd += [
                "run",
                self.scenario,
                "--clock",
                self.clock,
                "--run-id",
                str(self.seed & 0xFFFF),
            ]
        cmd += ["--seed", str(self.seed), *self.bus]
        for key, value in sorted(self.overrides.items()):
            cmd += ["--set", f"{key}={toml_value(value)}"]
        for fault in self.faults:
            cmd += ["--fault", fault]
        return cmd + ["--out", out_dir] + ([] if figures else ["--no-figures"])


def toml_value(value: Any) -> str:
    """A value as `--set` parses it (TOML)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return json.dumps(value)
    return repr(value)


def fault_kind(text: str) -> str:
    return text.split(":", 1)[0].strip()


def cell_clock(group: Group) -> str:
    """The group's clock; "auto": lockstep for a process fault or a bus of its own, else sim."""
    if group.clock != "auto":
        return group.clock
    processes = group.bus or any(fault_kind(f) in PROCESS_FAULTS for f in group.faults)
    return "lockstep" if processes else "sim"


def expand(matrix: Matrix) -> list[Cell]:
    """Every cell of the matrix, in the file's order; scenario keys and values are checked
    (loading each scenario with its overrides), so a bad `--set` fails before any run."""
    cells: list[Cell] = []
    for group in matrix.groups:
        for scenario in group.scenarios:
            for overrides, point, extra in _override_sets(group, scenario, matrix):
                checks = _with_checks(group.checks, extra)
                for seed in group.seeds:
                    cell = _cell(group, scenario, overrides, seed)
                    cells.append(replace(cell, sweep=point, checks=checks))
    ids = [c.id for c in cells]
    dup = sorted({i for i in ids if ids.count(i) > 1})
    if dup:
        raise MatrixError(f"{matrix.path}: cells repeated (same run twice): {dup}")
    return cells


def _cell(group: Group, scenario: str, overrides: dict[str, Any], seed: int) -> Cell:
    cell = Cell(
        id="",
        group=group.name,
        scenario=scenario,
        faults=group.faults,
        seed=seed,
        overrides=dict(sorted(overrides.items())),
        clock=cell_clock(group),
        timeout_s=group.timeout_s,
        checks=group.checks,
        bus=group.bus,
    )
    digest = hashlib.sha256(json.dumps(cell.spec(), sort_keys=True).encode()).hexdigest()[:8]
    return replace(cell, id=f"{group.name}-{scenario}-s{seed}-{digest}")


Point = tuple[dict[str, Any], str, tuple[CheckSpec, ...]]
"""A point of a sweep: its overrides, its label and its extra checks."""


def _with_checks(
    checks: tuple[CheckSpec, ...], extra: tuple[CheckSpec, ...]
) -> tuple[CheckSpec, ...]:
    """The group's checks and a point's extra ones, each label once."""
    labels = {c.label() for c in checks}
    return checks + tuple(c for c in extra if c.label() not in labels)


def _override_sets(group: Group, scenario: str, matrix: Matrix) -> list[Point]:
    """The group's overrides at each point of its sweep (or grid), with the point's label and
    extra checks."""
    where = f"{matrix.path}: group {group.name}, scenario {scenario}"
    base = dict(group.overrides)
    if group.sweep is None and not group.grid:
        _load(scenario, base, where)
        return [(base, "", ())]
    axes = [group.sweep] if group.sweep is not None else list(group.grid)
    points: list[Point] = [({}, "", ())]
    for axis in axes:
        points = [
            ({**o, **ao}, ", ".join(x for x in (lab, alab) if x), c + ac)
            for o, lab, c in points
            for ao, alab, ac in _axis_points(axis, scenario, base, where)
        ]
    sets = [({**base, **o}, lab, c) for o, lab, c in points]
    for s, _, _ in sets:
        _load(scenario, s, where)
    return sets


def _axis_points(sweep: Sweep, scenario: str, base: dict[str, Any], where: str) -> list[Point]:
    """One sweep's points: the overrides of its keys (values, or factors of the scenario's
    value with the group's overrides), labelled, with their extra checks."""
    keys = sweep.label or (
        sweep.keys[0] if len(sweep.keys) == 1 else "+".join(k.split(".")[-1] for k in sweep.keys)
    )
    if sweep.values:
        sets = [(dict.fromkeys(sweep.keys, v), f"{keys}={toml_value(v)}") for v in sweep.values]
    else:
        nominal = _load(scenario, base, where)
        sets = [
            (
                {k: float(f"{_value_at(nominal, k, where) * f:.10g}") for k in sweep.keys},
                f"{keys} x{f:g}",
            )
            for f in sweep.factors
        ]
    extra = sweep.point_checks or ((),) * len(sets)
    return [(o, lab, c) for (o, lab), c in zip(sets, extra, strict=True)]


def _load(scenario: str, overrides: dict[str, Any], where: str) -> Any:
    from hil.scenario.load import ScenarioError, load_scenario

    sets = [f"{k}={toml_value(v)}" for k, v in sorted(overrides.items())]
    try:
        return load_scenario(scenario, sets)
    except ScenarioError as exc:
        raise MatrixError(f"{where}: {exc}") from None


def _value_at(scenario: Any, key: str, where: str) -> float:
    section, *path = key.split(".")
    try:
        obj = scenario.section(section)
        for part in path:
            obj = getattr(obj, part)
    except (KeyError, AttributeError):
        raise MatrixError(f"{where}: sweep key {key!r} is not a scenario value") from None
    if isinstance(obj, bool) or not isinstance(obj, int | float):
        raise MatrixError(f"{where}: sweep key {key!r} is {obj!r}: factors need a number")
    return float(obj)
