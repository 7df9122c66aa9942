"""A campaign matrix: a TOML file of groups of cells, loaded by name or path and validated.

The file (docs/user-guide.md, "Campaigns", and docs/campaign.md)::

    description = "..."
    [defaults]                      # every key optional; each group inherits them
    scenarios = ["launch_flat"]
    seeds = [1]
    clock = "auto"                  # auto | sim | lockstep | realtime
    timeout_s = 180.0
    checks = ["exit_status", "no_exception", "log_complete", "no_stall", "lockup"]
    overrides = {"run.duration_s" = 7.0}

    [[groups]]
    name = "drop_tcu_20pct"
    faults = ["drop:target=tcu,rate=0.2"]   # or [[groups.faults]] tables: kind = "drop", ...
    extra_checks = [{reaction_latency_cycles_max = 5}]   # added to the defaults' checks
    sweep = {key = "clutch.kiss_point_mm", values = [3.5, 4.9]}   # or keys = [...], factors = [...]
    # a sweep's point_checks: one list of extra checks per value (or factor), in their order
    # grid = [{key = "clutch.mu", factors = [0.8, 1.2]}, {key = "clutch.kiss_point_mm",
    #         values = [3.5, 4.9]}]   # instead of sweep: every combination of the axes' points

A group's `checks` replaces the defaults' list, `extra_checks` adds to it, `overrides` is merged
over the defaults'. Every error names the file and the key (`MatrixError`).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from hil.campaign.checks import CheckSpec, parse_checks
from hil.campaign.errors import MatrixError
from hil.data import CAMPAIGNS, read_toml, resolve_shipped

CLOCKS = ("auto", "sim", "lockstep", "realtime")
DEFAULT_CHECKS = ("exit_status", "no_exception", "log_complete", "no_stall", "lockup")
DEFAULT_TIMEOUT_S = 180.0
_GROUP_KEYS = {
    "name",
    "description",
    "scenarios",
    "seeds",
    "clock",
    "timeout_s",
    "checks",
    "extra_checks",
    "overrides",
    "faults",
    "sweep",
    "grid",
    "bus",
}
_DEFAULT_KEYS = {"scenarios", "seeds", "clock", "timeout_s", "checks", "overrides", "bus"}
_BUS_KEYS = {"interface": str, "channel": str, "bitrate": int, "kwargs": dict}
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")


@dataclass(frozen=True)
class Sweep:
    """One-at-a-time sweep: every value (or factor of the scenario's value) of `keys` together."""

    keys: tuple[str, ...]
    values: tuple[Any, ...] = ()
    factors: tuple[float, ...] = ()
    label: str = ""  # how a point is named (default: the key, or the keys' last parts)
    point_checks: tuple[tuple[CheckSpec, ...], ...] = ()  # extra checks of each point, or ()


@dataclass(frozen=True)
class Group:
    name: str
    description: str
    scenarios: tuple[str, ...]
    seeds: tuple[int, ...]
    clock: str
    timeout_s: float
    checks: tuple[CheckSpec, ...]
    overrides: dict[str, Any]
    faults: tuple[str, ...]
    sweep: Sweep | None = None
    grid: tuple[Sweep, ...] = ()  # the axes of a grid sweep: every combination of their points
    bus: tuple[str, ...] = ()
    """The bus of the cells' runs as `hil run` options (``-i ... -c ... -b ... --bus-kwargs``);
    empty: each run's own private bus."""


@dataclass(frozen=True)
class Matrix:
    name: str
    path: Path
    description: str
    groups: tuple[Group, ...] = field(default_factory=tuple)


def resolve(name_or_path: str) -> Path:
    """A matrix file by path, or by name among the shipped ones (as scenarios are resolved)."""
    return resolve_shipped(name_or_path, CAMPAIGNS, "matrix", MatrixError)


def load_matrix(name_or_path: str) -> Matrix:
    path = resolve(name_or_path)
    raw = read_toml(path, MatrixError)
    where = str(path)
    unknown = set(raw) - {"description", "defaults", "groups"}
    if unknown:
        raise MatrixError(f"{where}: unknown top-level keys {sorted(unknown)}")
    defaults = _table(raw.get("defaults", {}), f"{where}: [defaults]")
    bad = set(defaults) - _DEFAULT_KEYS
    if bad:
        raise MatrixError(f"{where}: [defaults]: unknown keys {sorted(bad)}")
    groups_raw = raw.get("groups")
    if not isinstance(groups_raw, list) or not groups_raw:
        raise MatrixError(f"{where}: needs at least one [[groups]] table")
    groups = tuple(
        _group(g, defaults, f"{where}: groups[{i}]", path.parent) for i, g in enumerate(groups_raw)
    )
    names = [g.name for g in groups]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise MatrixError(f"{where}: group names must be unique, repeated: {dup}")
    return Matrix(
        name=path.stem,
        path=path,
        description=str(raw.get("description", "")),
        groups=groups,
    )


def _table(value: Any, where: str) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise MatrixError(f"{where}: expected a table, got {value!r}")
    return value


def _group(raw: Any, defaults: dict[str, Any], where: str, base_dir: Path) -> Group:
    raw = _table(raw, where)
    bad = set(raw) - _GROUP_KEYS
    if bad:
        raise MatrixError(f"{where}: unknown keys {sorted(bad)} (known: {sorted(_GROUP_KEYS)})")
    name = raw.get("name")
    if not isinstance(name, str) or not _NAME.match(name):
        raise MatrixError(f"{where}.name: a name of letters, digits, _ . - is needed, got {name!r}")
    where = f"{where} ({name})"

    def pick(key: str, fallback: Any) -> Any:
        return raw.get(key, defaults.get(key, fallback))

    scenarios = _list_of(pick("scenarios", ["launch_flat"]), str, f"{where}.scenarios")
    seeds = _list_of(pick("seeds", [1]), int, f"{where}.seeds")
    if any(s < 0 or s > 2**32 - 1 for s in seeds):
        raise MatrixError(f"{where}.seeds: a seed is in [0, 2**32 - 1], got {list(seeds)}")
    clock = pick("clock", "auto")
    if clock not in CLOCKS:
        raise MatrixError(f"{where}.clock: one of {list(CLOCKS)}, got {clock!r}")
    bus = _bus(pick("bus", None), f"{where}.bus")
    if bus and clock == "sim":
        raise MatrixError(
            f"{where}.bus: a sim cell runs on its in-process bus (clock lockstep or realtime)"
        )
    timeout_s = pick("timeout_s", DEFAULT_TIMEOUT_S)
    if not isinstance(timeout_s, int | float) or not 1.0 <= timeout_s <= 7200.0:
        raise MatrixError(f"{where}.timeout_s: seconds in [1, 7200], got {timeout_s!r}")
    checks_raw = list(pick("checks", list(DEFAULT_CHECKS)))
    checks_raw += list(raw.get("extra_checks", []))
    overrides = dict(_table(defaults.get("overrides", {}), f"{where}: defaults.overrides"))
    overrides.update(_table(raw.get("overrides", {}), f"{where}.overrides"))
    for key, value in overrides.items():
        _override_value(value, f"{where}.overrides.{key}")
    return Group(
        name=name,
        description=str(raw.get("description", "")),
        scenarios=scenarios,
        seeds=seeds,
        clock=clock,
        timeout_s=float(timeout_s),
        checks=parse_checks(checks_raw, f"{where}.checks"),
        overrides=overrides,
        faults=tuple(
            fault_text(f, f"{where}.faults[{i}]", base_dir)
            for i, f in enumerate(raw.get("faults", []))
        ),
        sweep=_sweep(raw["sweep"], f"{where}.sweep") if "sweep" in raw else None,
        grid=_grid(raw, f"{where}.grid"),
        bus=bus,
    )


def _bus(raw: Any, where: str) -> tuple[str, ...]:
    """``bus = { interface = "socketcan", channel = "vcan0", bitrate = 500000, kwargs = {...} }``
    as `hil run` options."""
    if raw is None:
        return ()
    raw = _table(raw, where)
    for key, value in raw.items():
        kind = _BUS_KEYS.get(key)
        if kind is None:
            raise MatrixError(f"{where}: unknown key {key!r} (known: {sorted(_BUS_KEYS)})")
        if not isinstance(value, kind) or isinstance(value, bool) or value in ("", {}):
            raise MatrixError(f"{where}.{key}: a {kind.__name__} is needed, got {value!r}")
    if "interface" not in raw:
        raise MatrixError(f"{where}: interface is required (a python-can interface)")
    out = ["--interface", raw["interface"]]
    if "channel" in raw:
        out += ["--channel", raw["channel"]]
    if "bitrate" in raw:
        out += ["--bitrate", str(raw["bitrate"])]
    kwargs = raw.get("kwargs", {})
    for key, value in kwargs.items():
        if not isinstance(value, str | int | float) or isinstance(value, bool):
            raise MatrixError(f"{where}.kwargs.{key}: a string or number, got {value!r}")
    if kwargs:
        out += ["--bus-kwargs", *(f"{k}={v}" for k, v in kwargs.items())]
    return tuple(out)


def _list_of(value: Any, kind: type, where: str) -> tuple[Any, ...]:
    if not isinstance(value, list) or not value:
        raise MatrixError(f"{where}: a non-empty list is needed, got {value!r}")
    if not all(isinstance(v, kind) and not isinstance(v, bool) for v in value):
        raise MatrixError(f"{where}: every item must be a {kind.__name__}, got {value!r}")
    return tuple(value)


def _override_value(value: Any, where: str) -> None:
    if not isinstance(value, str | int | float | bool):
        raise MatrixError(f"{where}: a number, string or boolean is needed, got {value!r}")


def _sweep(raw: Any, where: str, axis: bool = False) -> Sweep:
    raw = _table(raw, where)
    known = {"key", "keys", "values", "factors", "label"} | (set() if axis else {"point_checks"})
    bad = set(raw) - known
    if bad:
        raise MatrixError(f"{where}: unknown keys {sorted(bad)} (known: {sorted(known)})")
    if ("key" in raw) == ("keys" in raw):
        raise MatrixError(f'{where}: give either key = "section.key" or keys = [...]')
    keys = (raw["key"],) if "key" in raw else _list_of(raw["keys"], str, f"{where}.keys")
    if not all(isinstance(k, str) and "." in k for k in keys):
        raise MatrixError(f"{where}: keys are section.key strings, got {list(keys)}")
    if ("values" in raw) == ("factors" in raw):
        raise MatrixError(f"{where}: give either values = [...] or factors = [...]")
    label = str(raw.get("label", ""))
    if "values" in raw:
        values = raw["values"]
        if not isinstance(values, list) or not values:
            raise MatrixError(f"{where}.values: a non-empty list is needed")
        for v in values:
            _override_value(v, f"{where}.values")
        points = len(values)
        sweep = Sweep(keys=tuple(keys), values=tuple(values), label=label)
    else:
        factors = raw["factors"]
        if not isinstance(factors, list) or not factors:
            raise MatrixError(f"{where}.factors: a non-empty list is needed")
        if not all(isinstance(f, int | float) and not isinstance(f, bool) for f in factors):
            raise MatrixError(f"{where}.factors: numbers are needed, got {factors!r}")
        points = len(factors)
        sweep = Sweep(keys=tuple(keys), factors=tuple(float(f) for f in factors), label=label)
    if "point_checks" not in raw:
        return sweep
    return replace(sweep, point_checks=_point_checks(raw["point_checks"], points, where))


def _point_checks(raw: Any, points: int, where: str) -> tuple[tuple[CheckSpec, ...], ...]:
    where = f"{where}.point_checks"
    if not isinstance(raw, list) or len(raw) != points or not all(isinstance(x, list) for x in raw):
        raise MatrixError(
            f"{where}: one list of checks per point of the sweep ({points}) is needed, got {raw!r}"
        )
    return tuple(parse_checks(x, f"{where}[{i}]") for i, x in enumerate(raw))


def _grid(raw: dict[str, Any], where: str) -> tuple[Sweep, ...]:
    """The axes of ``grid = [{key = ..., values = [...]}, ...]`` (each a sweep without
    point_checks); () without a grid."""
    if "grid" not in raw:
        return ()
    if "sweep" in raw:
        raise MatrixError(f"{where}: give either sweep = {{...}} or grid = [...], not both")
    axes_raw = raw["grid"]
    if not isinstance(axes_raw, list) or len(axes_raw) < 2:
        raise MatrixError(
            f"{where}: a list of at least two axes (tables like a sweep) is needed, got {axes_raw!r}"
        )
    axes = tuple(_sweep(a, f"{where}[{i}]", axis=True) for i, a in enumerate(axes_raw))
    keys = [k for a in axes for k in a.keys]
    dup = sorted({k for k in keys if keys.count(k) > 1})
    if dup:
        raise MatrixError(f"{where}: a key may be on one axis only, repeated: {dup}")
    return axes


def fault_text(raw: Any, where: str, base_dir: Path) -> str:
    """A fault of the matrix (the CLI form ``kind:key=value,...`` or a table with ``kind``) as
    its canonical text; checked by `hil.faults.parse_fault` where that module exists. A table's
    relative ``log`` (a replay's recording), in either form, is relative to the matrix file's
    folder."""
    if isinstance(raw, dict):
        raw = dict(raw)
        if isinstance(raw.get("log"), str) and not Path(raw["log"]).is_absolute():
            raw["log"] = str(base_dir / raw["log"])
        kind = raw.pop("kind", None)
        if not isinstance(kind, str) or not kind:
            raise MatrixError(f'{where}: a fault table needs kind = "..."')
        text = kind + (":" + ",".join(f"{k}={_plain(v)}" for k, v in raw.items()) if raw else "")
    elif isinstance(raw, str) and raw:
        text = raw
    else:
        raise MatrixError(f"{where}: a fault is a string KIND:key=value,... or a table")
    try:
        from hil.faults import parse_fault  # the fault-injection module
    except ImportError:
        return text
    try:
        return str(parse_fault(text, base_dir=base_dir))
    except ValueError as exc:
        raise MatrixError(f"{where}: {exc}") from None


def _plain(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    text = str(value)
    return f'"{text}"' if any(c in text for c in ",=;:") else text
