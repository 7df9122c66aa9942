"""Scenarios: TOML files of parameter sections, loaded by name or path, with overrides.

A scenario file has optional top-level ``description`` and one table per section; every
section is optional and every key defaults to the dataclass default. The sections are the typed
fields of `Scenario` (``scenario.tcu`` is a `TcuParams`); a field whose type is itself a
dataclass is a sub-table (``[tcu.mpc]``, ``[tcu.ident]``, ``[tcu.clutch_map]``).

Overrides are ``section.key=value`` strings (the CLI's ``--set``), ``section.table.key=value``
for a sub-table (``tcu.mpc.prediction_horizon=12``); the value is parsed as TOML (``0.3``,
``5``, ``true``, ``[4.2, 4.3]``, ``"ecu"``; a bare word is taken as a string). Unknown sections
or keys and wrong types raise ``ScenarioError`` naming the key and the file.
"""

from __future__ import annotations

import dataclasses
import enum
import tomllib
import types
import typing
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from firmware_sim._checks import require_count, require_ranges, with_ranges
from firmware_sim.ecu import EcuParams
from firmware_sim.tcu.params import TcuParams
from firmware_sim.timebase import STEP_S
from hil.data import DEFAULT_SCENARIO as DEFAULT_SCENARIO  # re-exported
from hil.data import SCENARIOS, data_path, read_toml, resolve_shipped, shipped_names
from hil.errors import UsageError
from hil.faults.spec import FaultError, FaultSpec, fault_from_table
from hil.plant.params import (
    ActuatorParams,
    ClutchParams,
    DriverParams,
    EngineParams,
    NoiseParams,
    PlantParams,
    RoadParams,
    VehicleParams,
)
from hil.scenario.openloop import OpenLoopParams

SCENARIO_DIR = data_path(SCENARIOS)


class ScenarioError(UsageError, ValueError):
    """A scenario file or override is invalid; the message names the key and the file."""


MAX_DURATION_S = 3600.0
"""The longest run a scenario may ask for: an hour (360 000 steps)."""
MAX_SEED = 2**32 - 1
WIRES = {
    "none": None,
    "can125k": 125_000,
    "can250k": 250_000,
    "can500k": 500_000,
    "can1m": 1_000_000,
}
"""The CAN wire models of ``run.wire`` (`hil.run.wire`) and their bitrates [bit/s]; "none": the
rig's own buses, every frame at once."""


@with_ranges({"duration_s": (0.01, MAX_DURATION_S), "seed": (0, MAX_SEED)})
@dataclass(frozen=True)
class RunParams:
    """How long to run (one 10 ms step to an hour), with which seed (a 32-bit unsigned
    integer, as numpy's and most test benches' generators take) and on which wire (`WIRES`:
    a classic CAN bus's timing in ``hil sim`` and lockstep runs, `hil.run.wire`)."""

    duration_s: float = 7.0
    seed: int = 1
    wire: str = "none"

    def __post_init__(self) -> None:
        require_ranges(self)
        require_count("RunParams.seed", self.seed, 0)
        if self.wire not in WIRES:
            raise ValueError(f"RunParams.wire: one of {', '.join(WIRES)}, got {self.wire!r}")

    @property
    def wire_bitrate(self) -> int | None:
        """The wire's bitrate [bit/s], None without a wire model."""
        return WIRES[self.wire]


_TOP_LEVEL_KEYS = ("description", "faults")


@dataclass(frozen=True)
class Scenario:
    """One parameter dataclass per section (the typed fields), plus the name and source."""

    name: str
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    clutch: ClutchParams = field(default_factory=ClutchParams)
    actuator: ActuatorParams = field(default_factory=ActuatorParams)
    engine: EngineParams = field(default_factory=EngineParams)
    road: RoadParams = field(default_factory=RoadParams)
    noise: NoiseParams = field(default_factory=NoiseParams)
    driver: DriverParams = field(default_factory=DriverParams)
    ecu: EcuParams = field(default_factory=EcuParams)
    openloop: OpenLoopParams = field(default_factory=OpenLoopParams)
    run: RunParams = field(default_factory=RunParams)
    tcu: TcuParams = field(default_factory=TcuParams)
    description: str = ""
    path: Path | None = None
    overrides: tuple[str, ...] = ()
    faults: tuple[FaultSpec, ...] = ()
    """The file's ``[[faults]]`` tables (`hil.faults`), in order."""

    def __post_init__(self) -> None:
        self.plant_params()  # the plant's sections fit together (the clutch within the stroke)
        check_time_bases({"tcu": self.tcu, "ecu": self.ecu})

    def section(self, name: str) -> Any:
        if name in SECTIONS:
            return getattr(self, name)
        raise KeyError(f"scenario {self.name!r} has no section {name!r}")

    def plant_params(self) -> PlantParams:
        return PlantParams(
            vehicle=self.vehicle,
            clutch=self.clutch,
            actuator=self.actuator,
            engine=self.engine,
            road=self.road,
            noise=self.noise,
            driver=self.driver,
        )

    def as_dict(self) -> dict[str, Any]:
        """Every section's values (TOML-compatible types, sub-tables as nested dicts, None for
        an unset optional value), e.g. for a run's metadata."""
        out: dict[str, Any] = {"name": self.name, "description": self.description}
        for name in SECTIONS:
            out[name] = _to_plain(dataclasses.asdict(self.section(name)))
        out["faults"] = [f.text for f in self.faults]
        return out


#: The sections of `Scenario` (every field whose type is a dataclass) and their classes, in order.
SECTIONS: dict[str, type] = {
    name: tp
    for name, tp in typing.get_type_hints(Scenario).items()
    if isinstance(tp, type) and dataclasses.is_dataclass(tp)
}


def time_bases(sections: Mapping[str, Any]) -> list[tuple[str, Any]]:
    """Every step period of the firmware sections (``tcu.dt_s``, ``tcu.mpc.dt_s``,
    ``ecu.dt_s``: each key ``dt_s`` at any depth of ``tcu`` and ``ecu``) as (key, value), from
    the sections as tables (a file's, overrides applied) or as their parameter dataclasses."""
    found: list[tuple[str, Any]] = []

    def walk(prefix: str, table: Any) -> None:
        for key, value in _items(table):
            if _items(value):
                walk(f"{prefix}.{key}", value)
            elif key == "dt_s":
                found.append((f"{prefix}.dt_s", value))

    for name in ("tcu", "ecu"):
        walk(name, sections.get(name, {}))
    return found


def _items(table: Any) -> list[tuple[str, Any]]:
    """A table's entries: a mapping's items, a dataclass instance's fields, else none."""
    if isinstance(table, Mapping):
        return list(table.items())
    if dataclasses.is_dataclass(table) and not isinstance(table, type):
        return [(f.name, getattr(table, f.name)) for f in dataclasses.fields(table)]
    return []


def check_time_bases(sections: Mapping[str, Any]) -> None:
    """ValueError naming every step period of `sections` (`time_bases`) that is a number other
    than the rig's step (firmware_sim.timebase.STEP_S)."""
    off = [
        f"{key}={value!r}"
        for key, value in time_bases(sections)
        if isinstance(value, int | float) and not isinstance(value, bool) and value != STEP_S
    ]
    if off:
        raise ValueError(
            f"{', '.join(off)}: the rig steps every {STEP_S} s (firmware_sim.timebase.STEP_S) "
            "and a firmware discretised at another step is silently wrong; leave "
            f"{'this key' if len(off) == 1 else 'these keys'} out or set {STEP_S}"
        )


def _to_plain(v: Any) -> Any:
    if isinstance(v, dict):
        return {k: _to_plain(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_to_plain(x) for x in v]
    if isinstance(v, enum.Enum):
        return v.name
    return v


def list_scenarios() -> list[str]:
    """Names of the scenarios shipped in ``hil/data/scenarios``."""
    return shipped_names(SCENARIOS)


def _resolve(name_or_path: str | Path) -> Path:
    return resolve_shipped(name_or_path, SCENARIOS, "scenario", ScenarioError)


# ---------------------------------------------------------------------------- type checking
def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", None) or str(tp).replace("typing.", "")


def _coerce(value: Any, tp: Any, key: str) -> Any:
    """Check/convert a TOML value to the field type ``tp``; raise ScenarioError naming ``key``."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        errors = []
        for alt in typing.get_args(tp):
            if alt is type(None):
                continue
            try:
                return _coerce(value, alt, key)
            except ScenarioError as exc:
                errors.append(str(exc))
        raise ScenarioError(errors[-1] if errors else f"'{key}': unsupported type {tp}")
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, list | tuple):
            raise ScenarioError(f"'{key}': expected an array, got {type(value).__name__} {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], f"{key}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ScenarioError(
                f"'{key}': expected an array of {len(args)} values, got {len(value)}: {value!r}"
            )
        return tuple(
            _coerce(v, a, f"{key}[{i}]") for i, (v, a) in enumerate(zip(value, args, strict=True))
        )
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        if isinstance(value, str):
            try:
                return tp[value.upper()]
            except KeyError:
                pass
        elif isinstance(value, int) and not isinstance(value, bool):
            try:
                return tp(value)
            except ValueError:
                pass
        raise ScenarioError(f"'{key}': expected one of {[m.name for m in tp]}, got {value!r}")
    if tp is bool:
        if isinstance(value, bool):
            return value
    elif tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
    elif tp is float:
        if isinstance(value, int | float) and not isinstance(value, bool):
            return float(value)
    elif tp is str:
        if isinstance(value, str):
            return value
    else:
        raise ScenarioError(f"'{key}': unsupported field type {_type_name(tp)}")
    raise ScenarioError(f"'{key}': expected {_type_name(tp)}, got {type(value).__name__} {value!r}")


def _build_section(
    name: str, values: Mapping[str, Any], source: str, origins: Mapping[str, str]
) -> Any:
    """Build section ``name``; ``origins`` maps a (dotted) key to the override that set it."""
    return _build(SECTIONS[name], name, values, source, origins)


def _build(
    cls: type, path: str, values: Mapping[str, Any], source: str, origins: Mapping[str, str]
) -> Any:
    """Build the dataclass ``cls`` of table ``path`` (``tcu``, ``tcu.mpc``) from its values; a
    field whose type is a dataclass is built from its sub-table."""
    hints = typing.get_type_hints(cls)
    known = [f.name for f in dataclasses.fields(cls) if f.init]
    kwargs = {}
    for key, value in values.items():
        set_by = [t for k, t in origins.items() if k == key or k.startswith(key + ".")]
        where = source + (f": override {set_by[-1]!r}" if set_by else "")
        if key not in known:
            raise ScenarioError(
                f"{where}: unknown key '{path}.{key}' (known keys of [{path}]: {', '.join(known)})"
            )
        tp = hints[key]
        if isinstance(tp, type) and dataclasses.is_dataclass(tp):
            if not isinstance(value, dict):
                raise ScenarioError(f"{where}: '{path}.{key}' must be a table [{path}.{key}]")
            prefix = key + "."
            inner = {k[len(prefix) :]: t for k, t in origins.items() if k.startswith(prefix)}
            kwargs[key] = _build(tp, f"{path}.{key}", value, source, inner)
            continue
        try:
            kwargs[key] = _coerce(value, tp, f"{path}.{key}")
        except ScenarioError as exc:
            raise ScenarioError(f"{where}: {exc}") from None
    try:
        return cls(**kwargs)
    except ValueError as exc:
        via = [text for k, text in origins.items() if k.split(".")[0] in values]
        where = source + (f" (with overrides {via})" if via else "")
        raise ScenarioError(f"{where}: {_keyed(str(exc), cls, path)}") from None


def _keyed(message: str, cls: type, path: str) -> str:
    """A parameter check's message with the scenario key of the value it names:
    ``VehicleParams.mass_kg must ...`` (or ``mass_kg must ...``) becomes ``vehicle.mass_kg must
    ...``; any other message is prefixed with its table, ``[vehicle] ...``."""
    qualified = f"{cls.__name__}."
    if message.startswith(qualified):
        return f"{path}.{message[len(qualified) :]}"
    head = message.split(" ", 1)[0].split("[", 1)[0].split(".", 1)[0]
    if head in {f.name for f in dataclasses.fields(cls)}:
        return f"{path}.{message}"
    return f"[{path}] {message}"


def parse_override(text: str) -> tuple[str, str, Any]:
    """Split ``section.key=value`` (or ``section.table.key=value``) into (section, key, value
    parsed as TOML); the key of a sub-table's field is dotted (``mpc.prediction_horizon``)."""
    if "=" not in text:
        raise ScenarioError(f"override {text!r}: expected section.key=value")
    lhs, raw = text.split("=", 1)
    parts = lhs.strip().split(".")
    if len(parts) < 2 or not all(parts):
        raise ScenarioError(f"override {text!r}: the key must be section.key")
    raw = raw.strip()
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw  # a bare word: a string (the field's type check still applies)
    except RecursionError:
        raise ScenarioError(f"override {lhs.strip()}: the value is nested too deeply") from None
    except ValueError as exc:  # an integer of more digits than int() takes
        raise ScenarioError(f"override {lhs.strip()}: {str(exc).split(';')[0]}") from None
    return parts[0], ".".join(parts[1:]), value


def _read_faults(data: dict[str, Any], source: str) -> tuple[FaultSpec, ...]:
    """The ``[[faults]]`` array of a scenario file, each table checked (`hil.faults`)."""
    tables = data.pop("faults", [])
    if not isinstance(tables, list):
        raise ScenarioError(f"{source}: 'faults' must be an array of tables [[faults]]")
    try:
        return tuple(
            fault_from_table(t, f"{source}: [[faults]] #{i + 1}") for i, t in enumerate(tables)
        )
    except FaultError as exc:
        raise ScenarioError(str(exc)) from None


def _read_file(path: Path) -> tuple[str, dict[str, dict[str, Any]], tuple[FaultSpec, ...]]:
    """(description, the tables by section) of a scenario file (its ``faults`` array goes to
    `_read_faults` first)."""
    source = str(path)
    data = read_toml(path, ScenarioError)
    faults = _read_faults(data, source)
    description = data.pop("description", "")
    if not isinstance(description, str):
        raise ScenarioError(f"{source}: 'description' must be a string")
    raw: dict[str, dict[str, Any]] = {}
    for key, value in data.items():
        if key not in SECTIONS:
            raise ScenarioError(
                f"{source}: unknown section '{key}' (known sections: {', '.join(SECTIONS)})"
            )
        if not isinstance(value, dict):
            raise ScenarioError(f"{source}: '{key}' must be a table [{key}]")
        raw[key] = value
    return description, raw, faults


def _apply_overrides(
    raw: dict[str, dict[str, Any]], overrides: Sequence[str], source: str
) -> dict[str, dict[str, str]]:
    """Write the overrides into raw; returns, per section, the override that set each key."""
    origins: dict[str, dict[str, str]] = {}
    for text in overrides:
        try:
            section, key, value = parse_override(text)
        except ScenarioError as exc:
            raise ScenarioError(f"{source}: {exc}") from None
        if section not in SECTIONS:
            raise ScenarioError(
                f"{source}: override {text!r}: unknown section '{section}' "
                f"(known sections: {', '.join(SECTIONS)})"
            )
        table = raw.setdefault(section, {})
        *tables, leaf = key.split(".")
        for depth, name in enumerate(tables):
            table = table.setdefault(name, {})
            if not isinstance(table, dict):
                inner = ".".join([section, *tables[: depth + 1]])
                raise ScenarioError(f"{source}: override {text!r}: '{inner}' is not a table")
        table[leaf] = value
        origins.setdefault(section, {})[key] = text
    return origins


def load_scenario(name_or_path: str | Path, overrides: Sequence[str] = ()) -> Scenario:
    """Load a scenario by name (file stem in ``hil/scenarios``) or path, then apply overrides."""
    if isinstance(overrides, str):
        raise ScenarioError(f"overrides={overrides!r}: pass a sequence of 'section.key=value'")
    path = _resolve(name_or_path)
    source = str(path)
    description, raw, faults = _read_file(path)
    origins = _apply_overrides(raw, overrides, source)
    try:
        check_time_bases(raw)  # before the sections: TcuParams would name only one of the keys
    except ValueError as exc:
        where = source + (f" (with overrides {list(overrides)})" if overrides else "")
        raise ScenarioError(f"{where}: {exc}") from None
    built = {
        name: _build_section(name, raw.get(name, {}), source, origins.get(name, {}))
        for name in SECTIONS
    }
    try:
        return Scenario(
            name=path.stem,
            description=description,
            path=path,
            overrides=tuple(overrides),
            faults=faults,
            **built,
        )
    except ValueError as exc:  # the sections do not fit together
        where = source + (f" (with overrides {list(overrides)})" if overrides else "")
        raise ScenarioError(f"{where}: {exc}") from None
