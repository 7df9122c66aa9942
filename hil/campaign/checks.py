"""Pass criteria of a campaign cell, as data: parsed from the matrix, evaluated on a run's outcome.

A check is a name (``"no_stall"``) or a one-key table with its limit
(``{safe_state_within_s = 0.2}``); ``{metric = "max_jerk_m_s3", max = 10.0}`` bounds any number
of metrics.json, ``{every_launch = "engagement_time_s", max = 1.5}`` that number of every launch
(metrics.json ``launches``). Every check gives a `CheckResult` with the value it saw and the limit, so a
reader sees why a cell passed or failed. Evaluated from the cell's exit status, stderr, its
metrics.json and the `faults` record in it (docs/user-guide.md, "Campaigns").
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from typing import Any

from firmware_sim.timebase import STEP_S
from hil.campaign.errors import MatrixError


@dataclass(frozen=True)
class CheckSpec:
    name: str
    limit: Any = None
    metric: str | None = None  # the generic bound's metric (and the named bounds')
    bound: str | None = None  # "max" or "min"
    every_launch: bool = False  # the metric of every launch (metrics.json launches), the worst
    state: str | None = None  # safe_state_within_s: the TCU state required (any if None)
    code: str | None = None  # safe_state_within_s: TCU_Diag's fault code required (any if None)

    def label(self) -> str:
        if self.name == "metric":
            what = f"every launch {self.metric}" if self.every_launch else self.metric
            return f"{what} {'<=' if self.bound == 'max' else '>='} {self.limit:g}"
        return self.name if self.limit is None else f"{self.name}={self.limit:g}"


@dataclass(frozen=True)
class CheckResult:
    name: str
    passed: bool
    value: Any
    limit: Any
    reason: str

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


FLAGS: tuple[str, ...] = (
    "exit_status",
    "no_exception",
    "log_complete",
    "no_stall",
    "lockup",
    "no_breakaway",
)
FLAGS += ("faults_injected", "recovered", "intrusion_detected", "attack_rejected")
#: Named bounds on a metric: name -> (metrics.json key, "max" | "min").
BOUNDS = {
    "engagement_time_max_s": ("engagement_time_s", "max"),
    "max_jerk_max_m_s3": ("max_jerk_m_s3", "max"),
    "min_engine_speed_min_rad_s": ("min_engine_speed_rad_s", "min"),
    "kisspoint_error_max_mm": ("kisspoint_error_mm", "max"),
}
LIMITED: tuple[str, ...] = (
    "safe_state_within_s",
    "reaction_latency_cycles_max",
    "recovery_within_s",
)
LIMITED += ("exit_status",)  # {exit_status = 1}: the run must end with that status
KNOWN = FLAGS + tuple(BOUNDS) + LIMITED + ("metric", "every_launch")


def parse_checks(raw: Sequence[Any], where: str) -> tuple[CheckSpec, ...]:
    specs = []
    for i, item in enumerate(raw):
        try:
            specs.append(_parse(item))
        except ValueError as exc:
            raise MatrixError(f"{where}[{i}]: {exc} (known checks: {', '.join(KNOWN)})") from None
    names = [s.label() for s in specs]
    return tuple(s for i, s in enumerate(specs) if s.label() not in names[:i])


def _number(value: Any, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ValueError(f"{what} needs a finite number, got {value!r}")
    return float(value)


def _parse(item: Any) -> CheckSpec:
    if isinstance(item, str):
        if item not in FLAGS:
            raise ValueError(f"unknown check {item!r}")
        return CheckSpec(item)
    if not isinstance(item, dict) or not item:
        raise ValueError(f"a check is a name or a table, got {item!r}")
    for form in ("metric", "every_launch"):
        if form not in item:
            continue
        given = [b for b in ("max", "min") if b in item]
        if set(item) - {form, "max", "min"} or len(given) != 1:
            raise ValueError(f'{item!r}: give {form} = "key" and one of max = X, min = X')
        limit = _number(item[given[0]], f"{item[form]} {given[0]}")
        every = form == "every_launch"
        return CheckSpec(
            "metric", limit, metric=str(item[form]), bound=given[0], every_launch=every
        )
    state, code = item.get("state"), item.get("code")
    keys = [k for k in item if k not in ("state", "code")]
    if len(keys) != 1:
        raise ValueError(f"{item!r}: one check per table")
    (name,) = keys
    if (state is not None or code is not None) and name != "safe_state_within_s":
        raise ValueError(f"{item!r}: state = ... and code = ... go only with safe_state_within_s")
    limit = _number(item[name], name)
    if name in BOUNDS:
        metric, bound = BOUNDS[name]
        return CheckSpec("metric", limit, metric=metric, bound=bound)
    if name not in LIMITED:
        raise ValueError(f"unknown check {name!r}")
    return CheckSpec(name, limit, state=state, code=code)


def evaluate(specs: Sequence[CheckSpec], outcome: dict[str, Any]) -> list[CheckResult]:
    """Every check of the cell on its outcome (`hil.campaign.execute`): the timeout first."""
    timeout = outcome.get("timeout_s")
    results = [
        CheckResult(
            "timeout",
            not outcome.get("timed_out"),
            round(float(outcome.get("wall_s") or 0.0), 2),
            timeout,
            "timeout" if outcome.get("timed_out") else "within the wall-time limit",
        )
    ]
    for spec in specs:
        results.append(_EVALUATORS[spec.name](spec, outcome))
    return results


def _g(value: Any) -> str:
    return f"{value:.4g}" if isinstance(value, float) else str(value)


def _result(spec: CheckSpec, ok: bool, value: Any, limit: Any, reason: str) -> CheckResult:
    return CheckResult(spec.label(), bool(ok), value, limit, reason)


def _metrics(outcome: dict[str, Any]) -> dict[str, Any] | None:
    m = outcome.get("metrics")
    return m if isinstance(m, dict) else None


def _no_metrics(spec: CheckSpec, limit: Any = None) -> CheckResult:
    return _result(spec, False, None, limit, "no metrics.json (the run did not finish)")


def _exit_status(spec: CheckSpec, o: dict[str, Any]) -> CheckResult:
    code, want = o.get("exit_status"), 0 if spec.limit is None else int(spec.limit)
    return _result(spec, code == want, code, want, f"exit status {code}")


def _intrusion(spec: CheckSpec, o: dict[str, Any]) -> CheckResult:
    said = o.get("intrusion")
    reason = said or "no node named an intruder (IntrusionError)"
    return _result(spec, said is not None, said, None, reason)


ATTACKS = ("spoof", "replay")  # frames of rig messages from outside, without a key


def _attack_rejected(spec: CheckSpec, o: dict[str, Any]) -> CheckResult:
    """With SecOC on: every frame an attack put on the bus judged forged (failed MAC) or stale
    by the recorder's verification (``bus.auth``), so none of them entered the figures."""
    faults = _faults_of(spec, o)
    if isinstance(faults, CheckResult):
        return faults
    m = _metrics(o) or {}
    auth = m.get("authentication") or {}
    verdicts = auth.get("verdicts") or {}
    forged = int(verdicts.get("failed MAC", 0)) + int(verdicts.get("stale", 0))
    sent = sum(int(f.get("events") or 0) for f in faults if f.get("kind") in ATTACKS)
    if not auth.get("verified"):
        return _result(spec, False, None, sent, "the run's frames were not verified (SecOC off?)")
    reason = f"{forged} frames judged forged or stale of {sent} injected"
    return _result(spec, sent > 0 and forged >= sent, forged, sent, reason)


def _breakaways(m: dict[str, Any]) -> str:
    broke = [s.get("index") for s in m.get("stops") or [] if s.get("standstill_breakaway")]
    if broke:
        return f"a held wheel moved before the launch request in stops {broke}"
    return f"no held wheel moved in {len(m.get('stops') or [])} stops"


def _no_exception(spec: CheckSpec, o: dict[str, Any]) -> CheckResult:
    exc = o.get("exception")
    return _result(spec, exc is None, exc, None, exc or "no traceback on stderr")


def _flag(key: str, good: bool, say: Callable[[dict[str, Any]], str]) -> Callable[..., Any]:
    def check(spec: CheckSpec, o: dict[str, Any]) -> CheckResult:
        m = _metrics(o)
        if m is None:
            return _no_metrics(spec)
        return _result(spec, m.get(key) is good, m.get(key), good, say(m))

    return check


def _faults_of(spec: CheckSpec, o: dict[str, Any]) -> list[dict[str, Any]] | CheckResult:
    m = _metrics(o)
    if m is None:
        return _no_metrics(spec, spec.limit)
    faults = m.get("faults")
    if not isinstance(faults, list) or not faults:
        return _result(spec, False, None, spec.limit, "metrics.json records no faults")
    return faults


def _faults_injected(spec: CheckSpec, o: dict[str, Any]) -> CheckResult:
    faults = _faults_of(spec, o)
    if isinstance(faults, CheckResult):
        return faults
    events = [f.get("events") or 0 for f in faults]
    idle = [f.get("fault") for f, n in zip(faults, events, strict=True) if n <= 0]
    reason = f"never injected: {idle}" if idle else f"events injected: {events}"
    return _result(spec, not idle, events, "> 0", reason)


def _per_fault(
    measure: Callable[[CheckSpec, dict[str, Any]], tuple[bool, Any, str]],
) -> Callable[..., CheckResult]:
    """A check that every fault's reaction must pass; the value is the worst fault's."""

    def check(spec: CheckSpec, o: dict[str, Any]) -> CheckResult:
        faults = _faults_of(spec, o)
        if isinstance(faults, CheckResult):
            return faults
        seen = [(f.get("fault"), *measure(spec, f.get("reaction") or {})) for f in faults]
        bad = [s for s in seen if not s[1]]
        fault, ok, value, reason = bad[0] if bad else seen[-1]
        return _result(spec, ok, value, spec.limit, f"{fault}: {reason}")

    return check


def _safe_state(spec: CheckSpec, r: dict[str, Any]) -> tuple[bool, Any, str]:
    state, cycles = r.get("tcu_state"), r.get("latency_cycles")
    since = f" from {r['reference']} at {_g(r.get('reference_s'))} s" if r.get("reference") else ""
    if state is None or cycles is None:
        why = f" ({r['reference']})" if since else ""
        return False, None, "the TCU entered no reaction state" + why
    if spec.state is not None and state != spec.state:
        return False, state, f"the TCU entered {state}, not {spec.state}"
    if spec.code is not None and r.get("fault_code") != spec.code:
        return False, r.get("fault_code"), f"fault code {r.get('fault_code')}, not {spec.code}"
    latency_s = round(cycles * STEP_S, 4)
    code = f" ({r['fault_code']})" if r.get("fault_code") else ""
    return (
        latency_s <= spec.limit,
        latency_s,
        f"{state}{code} after {latency_s:g} s ({cycles} cycles){since}",
    )


def _latency(spec: CheckSpec, r: dict[str, Any]) -> tuple[bool, Any, str]:
    cycles = r.get("latency_cycles")
    if cycles is None:
        return False, None, "no reaction of the TCU"
    return cycles <= spec.limit, cycles, f"{r.get('tcu_state')} after {cycles} cycles"


def _recovered(spec: CheckSpec, r: dict[str, Any]) -> tuple[bool, Any, str]:
    rec = r.get("recovered")
    return rec is True, rec, "recovered" if rec else "did not recover"


def _recovery_within(spec: CheckSpec, r: dict[str, Any]) -> tuple[bool, Any, str]:
    rec_s = r.get("recovery_s")
    if r.get("recovered") is not True or rec_s is None:
        return False, None, "did not recover"
    return rec_s <= spec.limit, rec_s, f"recovered after {rec_s:g} s"


def _metric(spec: CheckSpec, o: dict[str, Any]) -> CheckResult:
    m = _metrics(o)
    if m is None:
        return _no_metrics(spec, spec.limit)
    if spec.every_launch:
        return _every_launch(spec, m)
    value = m.get(spec.metric or "")
    if not isinstance(value, int | float) or isinstance(value, bool):
        why = (m.get("figures_withheld") or [None])[0] if m.get("figures_withheld") else None
        reason = f"{spec.metric} is {value!r}" + (f" ({why})" if why else "")
        return _result(spec, False, value, spec.limit, reason)
    ok = value <= spec.limit if spec.bound == "max" else value >= spec.limit
    return _result(spec, ok, value, spec.limit, f"{spec.metric} = {value:.4g}")


def _every_launch(spec: CheckSpec, m: dict[str, Any]) -> CheckResult:
    """The metric of every launch within the bound; the value is the worst launch's (or the
    first that has no number)."""
    launches = m.get("launches")
    if not isinstance(launches, list) or not launches:
        return _result(spec, False, None, spec.limit, "metrics.json records no launches")
    values: list[Any] = [
        x.get(spec.metric or "") if isinstance(x, dict) else None for x in launches
    ]
    for i, v in enumerate(values):
        if not isinstance(v, int | float) or isinstance(v, bool) or not math.isfinite(v):
            return _result(spec, False, v, spec.limit, f"launch {i}: {spec.metric} is {v!r}")
    worst = max(values) if spec.bound == "max" else min(values)
    ok = worst <= spec.limit if spec.bound == "max" else worst >= spec.limit
    i = values.index(worst)
    reason = f"{spec.metric} of {len(values)} launches: worst {worst:.4g} (launch {i})"
    return _result(spec, ok, worst, spec.limit, reason)


_EVALUATORS: dict[str, Callable[[CheckSpec, dict[str, Any]], CheckResult]] = {
    "exit_status": _exit_status,
    "no_exception": _no_exception,
    "log_complete": _flag(
        "log_complete",
        True,
        lambda m: f"{m.get('lost_frames')} frames lost, steps {m.get('missing_steps')}",
    ),
    "no_stall": _flag(
        "stalled", False, lambda m: f"min engine speed {_g(m.get('min_engine_speed_rad_s'))} rad/s"
    ),
    "lockup": _flag(
        "lockup_reached", True, lambda m: f"engagement time {_g(m.get('engagement_time_s'))} s"
    ),
    "no_breakaway": _flag("standstill_breakaway", False, _breakaways),
    "faults_injected": _faults_injected,
    "intrusion_detected": _intrusion,
    "attack_rejected": _attack_rejected,
    "recovered": _per_fault(_recovered),
    "safe_state_within_s": _per_fault(_safe_state),
    "reaction_latency_cycles_max": _per_fault(_latency),
    "recovery_within_s": _per_fault(_recovery_within),
    "metric": _metric,
}
