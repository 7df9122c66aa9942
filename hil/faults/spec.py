"""Faults as data: one grammar for the command line and scenario TOML (`parse_fault`,
`fault_from_table`), validated against the DBC, with a canonical text form (`FaultSpec.text`).

CLI: ``--fault KIND:key=value,key=value`` (repeatable); TOML: ``[[faults]]`` tables with
``kind = "drop"`` and the same keys. Times are seconds of the run (simulated time in ``hil
sim`` and lockstep, wall time in realtime); every window has ``start_s`` (default 0) and
``duration_s`` (default: to the end of the run); a random fault has a ``seed`` (default:
derived from the run's seed and the fault's text, `FaultSpec.seed_for`).
"""

from __future__ import annotations

import functools
import math
import zlib
from collections.abc import Mapping
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from hil.faults.checks import (  # noqa: F401  (re-exported)
    CLOCK_MESSAGES,
    COMMON,
    KILLABLE,
    KINDS,
    MAX_RATE_HZ,
    MODES,
    NODES,
    RANDOM_KINDS,
    SENSORS,
    FaultError,
    check_fault,
)
from hil.protocol import Protocol

KEY_ORDER = (
    "node", "target", "message", "signal", "sensor", "mode", "id", "rate", "rate_hz",
    "delay_s", "value", "delta_mm", "signals", "log", "dlc", "start_s", "duration_s", "seed",
)  # fmt: skip


@dataclass(frozen=True)
class FaultSpec:
    """One fault, validated. Unset keys are None; `text` is the canonical CLI form."""

    kind: str
    start_s: float = 0.0
    duration_s: float | None = None
    seed: int | None = None
    target: str | None = None
    message: str | None = None
    signal: str | None = None
    value: float | None = None
    rate: float | None = None
    delay_s: float | None = None
    sensor: str | None = None
    mode: str | None = None
    rate_hz: float | None = None
    signals: str | None = None
    log: str | None = None
    id: int | None = None
    dlc: int | None = None
    node: str | None = None
    delta_mm: float | None = None

    @property
    def text(self) -> str:
        parts = []
        for key in KEY_ORDER:
            v = getattr(self, key)
            if v is None or (key == "start_s" and v == 0.0):
                continue
            parts.append(f"{key}={_fmt(key, v)}")
        return self.kind + (":" + ",".join(parts) if parts else "")

    def __str__(self) -> str:
        return self.text

    @property
    def end_s(self) -> float:
        return math.inf if self.duration_s is None else self.start_s + self.duration_s

    def active(self, t_s: float) -> bool:
        """Inside the window [start_s, start_s + duration_s) (a half step of tolerance)."""
        return self.start_s - 1e-9 <= t_s < self.end_s - 1e-9

    def seed_for(self, run_seed: int) -> int:
        """The fault's seed: given, or derived from the run's seed and the fault's text."""
        if self.seed is not None:
            return self.seed
        return (zlib.crc32(self.text.encode()) ^ (run_seed * 2654435761)) % (1 << 32)

    @property
    def where(self) -> str:
        """The target a record names: a node, a message, a sensor or the actuator."""
        if self.kind in ("kill", "restart"):
            return str(self.node)
        if self.kind == "sensor":
            return f"plant.{self.sensor}"
        if self.kind == "actuator":
            return "plant.actuator"
        if self.kind == "kiss_shift":
            return "plant.clutch"
        if self.kind == "stuck_signal":
            return str(self.signal)
        if self.kind == "flood":
            return f"0x{self.id:03X}"
        if self.kind == "error_frames":
            return "bus"
        return ",".join(x for x in (self.target, self.message) if x) or "bus"

    def as_dict(self) -> dict[str, Any]:
        return {
            f.name: getattr(self, f.name) for f in fields(self) if getattr(self, f.name) is not None
        }


def _fmt(key: str, v: Any) -> str:
    if key == "id":
        return f"0x{v:03X}"
    if isinstance(v, float):
        return repr(v) if not v.is_integer() else f"{v:.1f}"
    text = str(v)
    return f'"{text}"' if any(c in text for c in ",=;:") or key == "signals" else text


def parse_fault(
    text: str, protocol: Protocol | None = None, base_dir: Path | None = None
) -> FaultSpec:
    """``KIND:key=value,...`` as a `FaultSpec`; `FaultError` naming the bad part. `base_dir`:
    the folder a relative ``log`` (a replay's recording) is relative to (None: the working
    directory)."""
    if not isinstance(text, str) or not text.strip():
        raise FaultError(f"--fault {text!r}: expected KIND:key=value,...")
    kind, _, rest = text.strip().partition(":")
    values: dict[str, str] = {}
    for item in _split(rest):
        key, eq, value = item.partition("=")
        key = key.strip()
        if not eq or not key:
            raise FaultError(f"--fault {text!r}: {item!r} is not key=value")
        if key in values:
            raise FaultError(f"--fault {text!r}: key {key!r} given twice")
        values[key] = value.strip().strip("\"'")
    try:
        return build_fault(kind.strip(), values, protocol, base_dir)
    except FaultError as exc:
        raise FaultError(f"--fault {text!r}: {exc}") from None


def _split(rest: str) -> list[str]:
    """Items separated by commas outside quotes."""
    items, cur, quote = [], "", ""
    for c in rest:
        if c in "\"'" and (not quote or quote == c):
            quote = "" if quote else c
        if c == "," and not quote:
            items.append(cur)
            cur = ""
        else:
            cur += c
    if cur.strip():
        items.append(cur)
    return [i for i in items if i.strip()]


def fault_from_table(
    table: Mapping[str, Any], where: str, protocol: Protocol | None = None
) -> FaultSpec:
    """A ``[[faults]]`` table of a scenario file; `where` names it in errors."""
    if not isinstance(table, Mapping) or "kind" not in table:
        raise FaultError(f'{where}: a [[faults]] table needs kind = "..."')
    values = {k: v for k, v in table.items() if k != "kind"}
    try:
        return build_fault(str(table["kind"]), values, protocol)
    except FaultError as exc:
        raise FaultError(f"{where}: {exc}") from None


_FLOAT_KEYS = {"start_s", "duration_s", "rate", "delay_s", "value", "rate_hz", "delta_mm"}
_INT_KEYS = {"seed", "id", "dlc"}


def _convert(key: str, value: Any) -> Any:
    if key in _FLOAT_KEYS:
        try:
            number = float(value)
        except (TypeError, ValueError):
            raise FaultError(f"{key}={value!r}: expected a number") from None
        if isinstance(value, bool) or not math.isfinite(number):
            raise FaultError(f"{key}={value!r}: expected a finite number")
        return number
    if key in _INT_KEYS:
        if isinstance(value, bool):
            raise FaultError(f"{key}={value!r}: expected an integer")
        try:
            return value if isinstance(value, int) else int(str(value), 0)
        except ValueError:
            raise FaultError(f"{key}={value!r}: expected an integer") from None
    return str(value)


def build_fault(
    kind: str,
    values: Mapping[str, Any],
    protocol: Protocol | None = None,
    base_dir: Path | None = None,
) -> FaultSpec:
    """A validated `FaultSpec` of `kind` from raw key values (a relative ``log`` taken from
    `base_dir`, if given)."""
    if kind not in KINDS:
        raise FaultError(f"unknown fault kind {kind!r} (kinds: {', '.join(KINDS)})")
    required, optional = KINDS[kind]
    allowed = set(required) | set(optional) | set(COMMON)
    for key in values:
        if key not in allowed:
            raise FaultError(
                f"{kind}: unknown key {key!r} (keys of {kind}: {', '.join(sorted(allowed))})"
            )
    missing = [k for k in required if k not in values]
    if missing:
        raise FaultError(f"{kind}: missing key(s) {', '.join(missing)}")
    converted = {k: _convert(k, v) for k, v in values.items()}
    if base_dir is not None and "log" in converted and not Path(converted["log"]).is_absolute():
        converted["log"] = str(base_dir / converted["log"])
    spec = FaultSpec(kind=kind, **converted)
    check_fault(spec, protocol or default_protocol())
    return spec


@functools.cache
def default_protocol() -> Protocol:
    """The packaged DBC's protocol, loaded once for every check."""
    return Protocol.shared()
