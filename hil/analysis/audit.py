"""Completeness of a bus log: which frames each step holds, which are lost, which steps miss one.

The DBC says what the rig sends: every message of the PLANT, the ECU and the TCU with a cycle
time goes out once per cycle, a 10 ms message every step and a 100 ms one (TCU_IdentStatus) at
every step whose index is a multiple of 10 (`StepSchedule`). A frame belongs to a step by the
plant's ``HIL_Tick``: the plant's frames come before the tick of their step, the ECU's and the
TCU's after it (`StepTracker`). The lockstep recorder (`hil.run.recorder`) uses both to know when it
holds all of a step; `hil decode`, `hil monitor` and `hil report` use them to count what a log
lacks (`LogAudit`):

- ``HIL_Tick`` numbers the steps: a jump of its StepIndex is a run of missing steps.
- A message's lost frames between two frames it has are counted from the steps between them
  and, for an E2E-protected message, its 4-bit alive counter: of the counts that fit the
  counter (modulo 15) the one nearest the steps elapsed, so 17 lost frames count as 17, not as
  the 2 a wrapping counter difference gives.
- With ``lockstep=True`` (every node steps on the tick) the count is exact for every message,
  from the first step to the last; in realtime the ECU and the TCU keep their own clocks, so
  their unprotected messages (TCU_ControlStatus, TCU_Diag, TCU_IdentStatus) are not audited and
  their protected ones only between frames the log has.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

from firmware_sim.timebase import STEP_S
from hil.protocol import FrameError, Protocol
from hil.protocol.e2e import COUNTER_MODULO
from hil.protocol.messages import HilTick
from hil.protocol.values import RunState

RIG_NODES = ("PLANT", "ECU", "TCU")
"""The nodes whose frames a run's log must hold (the LOGGER's acknowledgements are not among them)."""
MASTER = "PLANT"
PENDING_LIMIT = 4096
"""Plant frames a `StepTracker` holds for the next tick (the rig sends about ten a step); beyond
them, on a bus whose ticks stopped, the oldest is placed as `StepTracker.flush` places it."""


class StepSchedule:
    """The messages the rig sends per step, from the DBC's senders and cycle times."""

    def __init__(self, protocol: Protocol, *, authenticated: bool = True) -> None:
        """`authenticated`: the rig sends the SecOC crypto PDUs (not with ``--no-auth``)."""
        self.protocol = protocol
        self.tick_id = protocol.spec(HilTick.NAME).frame_id
        self.period_steps: dict[str, int] = {}
        self.master_names: set[str] = set()
        for spec in protocol.specs.values():
            if not spec.cycle_time_s or not set(spec.senders) & set(RIG_NODES):
                continue
            if spec.authentic_id is not None and not authenticated:
                continue
            self.period_steps[spec.name] = max(1, round(spec.cycle_time_s / STEP_S))
            if MASTER in spec.senders and spec.authentic_id != self.tick_id:
                self.master_names.add(spec.name)  # the tick's crypto PDU follows the tick
        self.protected = {n for n in self.period_steps if protocol.spec(n).e2e_data_id is not None}
        self.protected |= set(protocol.crypto_names) & set(self.period_steps)
        self._cycle = math.lcm(*self.period_steps.values()) if self.period_steps else 1
        """The schedule repeats after this many steps (`expected` is kept per residue)."""
        self._expected: dict[int, frozenset[str]] = {}

    def expected(self, step: int) -> frozenset[str]:
        """The messages the log must hold for step `step` (the tick included)."""
        residue = step % self._cycle
        names = self._expected.get(residue)
        if names is None:
            names = frozenset(n for n, p in self.period_steps.items() if residue % p == 0)
            self._expected[residue] = names
        return names


@dataclass
class Placed:
    """A frame placed on the step axis: its step, name (None: not a DBC message), for a tick its
    message, and what the caller passed with it (`item`)."""

    step: int
    name: str | None
    tick: HilTick | None = None
    item: Any = None


class StepTracker:
    """Places frames in log (or receive) order on the steps of the plant's ``HIL_Tick``.

    A frame of the plant belongs to the next tick's step: it is held until that tick comes (so
    a gap in the log cannot shift it), then returned with the tick (at most `PENDING_LIMIT`
    are held); the ECU's and the TCU's frames belong to the last tick's step and are returned
    at once.
    """

    def __init__(self, schedule: StepSchedule) -> None:
        self.schedule = schedule
        self.last_tick = -1
        self._names = {schedule.protocol.spec(n).frame_id: n for n in schedule.protocol.specs}
        self._pending: deque[Placed] = deque()
        self._finished_at: int | None = None
        self._tick_auth_ids = {
            p.crypto_id for p in schedule.protocol.secured.values() if p.epoch_shift is not None
        }

    def feed(self, frame_id: int, data: bytes, item: Any = None) -> list[Placed]:
        """The frames placed by this one, in order (none while a plant frame waits for its tick)."""
        name = self._names.get(frame_id)
        if frame_id == self.schedule.tick_id:
            try:
                tick = self.schedule.protocol.decode(frame_id, data).message
            except FrameError:
                return [Placed(max(self.last_tick, 0), None, None, item)]
            assert isinstance(tick, HilTick)
            if tick.run_state is RunState.FINISHED:
                self._finished_at = self.last_tick + 1  # its crypto PDU goes with it
                return [*self.flush(), Placed(self.last_tick + 1, name, tick, item)]
            self.last_tick = tick.step_index
            placed = [Placed(tick.step_index, p.name, None, p.item) for p in self._pending]
            self._pending.clear()
            return [*placed, Placed(tick.step_index, name, tick, item)]
        if name in self.schedule.master_names:
            self._pending.append(Placed(self.last_tick + 1, name, None, item))
            if len(self._pending) > PENDING_LIMIT:  # no tick for long: the oldest without it
                return [self._pending.popleft()]
            return []
        if self._finished_at is not None and frame_id in self._tick_auth_ids:
            return [Placed(self._finished_at, name, None, item)]
        return [Placed(max(self.last_tick, 0), name, None, item)]

    def flush(self) -> list[Placed]:
        """The plant frames still waiting for a tick, at the step after the last tick."""
        placed = list(self._pending)
        self._pending.clear()
        return placed


def ranges(steps: Iterable[int]) -> list[list[int]]:
    """Sorted steps as closed ranges: [1, 2, 3, 7] -> [[1, 3], [7, 7]]."""
    out: list[list[int]] = []
    for k in sorted(set(steps)):
        if out and k == out[-1][1] + 1:
            out[-1][1] = k
        else:
            out.append([k, k])
    return out


ENDED_EARLY = "the run ended before its last step (no end-of-run tick)"


@dataclass
class Completeness:
    """What a log lacks: `lost_frames` by message, the steps missing a frame (`missing_steps`,
    as closed ranges) and among them those the rig's own fault injection made (`injected_steps`)."""

    first_step: int | None
    last_step: int | None
    lost_by_message: dict[str, int] = field(default_factory=dict)
    missing_steps: list[list[int]] = field(default_factory=list)
    injected_steps: list[list[int]] = field(default_factory=list)
    unaudited: list[str] = field(default_factory=list)
    ended: bool | None = None
    """Whether the log holds the run's end-of-run tick (RunState finished); None: not asked
    (a log that is not a rig run's own, e.g. a `hil monitor` recording)."""

    @property
    def lost_frames(self) -> int:
        return sum(self.lost_by_message.values())

    @property
    def complete(self) -> bool:
        return self.first_step is not None and not self.missing_steps and self.ended is not False

    def gap_steps(self) -> list[list[int]]:
        """Every step without all its frames, lost or injected."""
        steps = [k for a, b in (*self.missing_steps, *self.injected_steps) for k in range(a, b + 1)]
        return ranges(steps)

    def as_dict(self) -> dict[str, Any]:
        return {
            "log_complete": self.complete,
            "steps_logged": None if self.first_step is None else [self.first_step, self.last_step],
            "lost_frames": self.lost_frames,
            "lost_frames_by_message": dict(sorted(self.lost_by_message.items())),
            "missing_steps": self.missing_steps,
            "injected_gap_steps": self.injected_steps,
            "unaudited_messages": self.unaudited,
            "run_ended": self.ended,
        }

    def text(self) -> str:
        if self.first_step is None:
            return "log: steps unknown (no HIL_Tick stream of one run)"
        span = f"steps {self.first_step}..{self.last_step}"
        if self.complete and not self.injected_steps:
            return f"log complete: {span}"
        parts = [f"{span}: {self.lost_frames} frames lost"]
        if self.ended is False:
            parts.append(ENDED_EARLY)
        if self.missing_steps:
            parts.append("missing steps " + ranges_text(self.missing_steps))
        if self.injected_steps:
            parts.append("injected gaps " + ranges_text(self.injected_steps))
        return ("log incomplete: " if not self.complete else "log complete: ") + ", ".join(parts)


def ranges_text(items: list[list[int]], limit: int = 8) -> str:
    """Closed step ranges as text: ``1-3, 7``."""
    text = ", ".join(f"{a}" if a == b else f"{a}-{b}" for a, b in items[:limit])
    return text + (f" (+{len(items) - limit} more)" if len(items) > limit else "")


class LogAudit:
    """Counts the frames a log lacks; feed every well-formed frame in log order (`add`)."""

    def __init__(
        self,
        protocol: Protocol,
        *,
        lockstep: bool = False,
        first_step: int | None = None,
        injected: Iterable[tuple[int, str]] = (),
        authenticated: bool | None = None,
        require_end: bool = False,
    ) -> None:
        """`first_step`: the step the log must start at (0 for a run's own log; default: its
        first tick). `injected`: (step, message) frames the rig's fault injection withheld.
        `authenticated`: whether the log must hold the SecOC crypto PDUs (None: if it has one).
        `require_end`: a rig run's own log, complete only with the end-of-run tick."""
        self.require_end = require_end
        self.ended = False
        self.schedule = StepSchedule(protocol)
        self.tracker = StepTracker(self.schedule)
        self.lockstep = lockstep
        self.first_step = first_step
        self.injected = set(injected)
        self._last: dict[str, tuple[int, int | None]] = {}
        self._first: dict[str, int] = {}
        self._ticks = _Ticks()
        self._missing: dict[str, list[int]] = {}
        self.authenticated = authenticated
        self._crypto = protocol.crypto_names
        self._link_shift = {i: p.link_counter_shift for i, p in protocol.crypto_by_id.items()}

    def audited(self, name: str) -> bool:
        s = self.schedule
        if name not in s.period_steps:
            return False
        if name in self._crypto and not self.authenticated:
            return False  # a log without SecOC has no crypto PDUs
        return self.lockstep or name in s.master_names or name in s.protected

    def add(self, frame_id: int, data: bytes, counter: int | None) -> None:
        """One frame whose CRC and ranges are good (its counter may be out of sequence); a
        crypto PDU counts by its LinkCounter (its authentic frame's alive counter)."""
        if counter is None and frame_id in self._link_shift:
            counter = (int.from_bytes(data, "little") >> self._link_shift[frame_id]) & 0x0F
        for placed in self.tracker.feed(frame_id, data, counter):
            self._count(placed)

    def _count(self, placed: Placed) -> None:
        name = placed.name
        if placed.tick is not None:
            if placed.tick.run_state is RunState.RUNNING:
                self._ticks.add(placed.tick.step_index)
            else:
                self.ended = True
            return
        if name in self._crypto and self.authenticated is None:
            self.authenticated = True
        if name is None or not self.audited(name):
            return
        if not self._ticks.count and name not in self.schedule.master_names:
            return  # before the first tick a follower's frame has no step
        step, counter = placed.step, placed.item
        self._first.setdefault(name, step)
        previous = self._last.get(name)
        self._last[name] = (step, counter)
        if previous is not None:
            period = self.schedule.period_steps[name]
            n = _frames_elapsed(step - previous[0], period, previous[1], counter)
            # lost frames lie between the two (a counter that says more: a restarted sender)
            lost = (previous[0] + i * period for i in range(1, n))
            self._missing.setdefault(name, []).extend(k for k in lost if k < step)

    def finish(self) -> Completeness:
        for placed in self.tracker.flush():
            self._count(placed)
        ticks = self._ticks
        ended = self.ended if self.require_end else None
        if not ticks.one_run():
            return Completeness(None, None, unaudited=self._unaudited(), ended=ended)
        assert ticks.first is not None and ticks.last is not None  # one run: ticks came
        first = ticks.first if self.first_step is None else self.first_step
        last = ticks.last
        missing: dict[str, set[int]] = {n: set(v) for n, v in self._missing.items()}
        missing[HilTick.NAME] = ticks.missing(first)
        for name, period in self.schedule.period_steps.items():
            if name == HilTick.NAME or not self.audited(name):
                continue
            if not (self.lockstep or name in self.schedule.master_names):
                continue  # a follower on its own clock: only the gaps between its frames
            lo = self._first.get(name, last + 1)
            hi = self._last[name][0] if name in self._last else last
            edge = [k for k in range(first, lo) if k % period == 0]
            edge += [k for k in range(hi + 1, last + 1) if k % period == 0]
            missing.setdefault(name, set()).update(edge)
        lost: dict[str, int] = {}
        lost_steps: set[int] = set()
        injected_steps: set[int] = set()
        for name, steps in missing.items():
            for k in steps:
                if (k, name) in self.injected:
                    injected_steps.add(k)
                else:
                    lost[name] = lost.get(name, 0) + 1
                    lost_steps.add(k)
        return Completeness(
            first,
            last,
            {n: c for n, c in lost.items() if c},
            ranges(lost_steps),
            ranges(injected_steps - lost_steps),
            self._unaudited(),
            ended,
        )

    def _unaudited(self) -> list[str]:
        return sorted(n for n in self.schedule.period_steps if not self.audited(n))


class _Ticks:
    """The ticks of a log in fixed memory (a monitor may run for days): the first, the last,
    how many, whether each was above the one before, and the steps between two ticks that
    none has (while they increase)."""

    def __init__(self) -> None:
        self.first: int | None = None
        self.last: int | None = None
        self.count = 0
        self.increasing = True
        self._gaps: list[tuple[int, int]] = []

    def add(self, step: int) -> None:
        last = self.last
        if last is None:
            self.first = step
        elif step <= last:
            self.increasing = False
            self._gaps = []  # not one run's ticks: no steps are missing (`one_run`)
        elif step > last + 1 and self.increasing:
            self._gaps.append((last + 1, step - 1))
        self.last = step
        self.count += 1

    def one_run(self) -> bool:
        """The ticks count one run's steps: increasing, and most steps between the first and
        the last have theirs (not a selftest's arbitrary indices, not two runs in a row)."""
        if not self.count or not self.increasing:
            return False
        assert self.first is not None and self.last is not None  # a tick came
        return 2 * self.count >= self.last - self.first + 1

    def missing(self, first: int) -> set[int]:
        """The steps from `first` to the last tick that no tick has (of one run's ticks)."""
        assert self.first is not None and self.last is not None  # `one_run`
        out = set(range(first, min(self.first, self.last + 1)))
        for a, b in self._gaps:
            out.update(range(max(a, first), b + 1))
        return out


def _frames_elapsed(steps: int, period: int, c0: int | None, c1: int | None) -> int:
    """How many cycles separate two frames of one message `steps` steps apart (1: none lost).

    With the alive counters: the count congruent to their difference (modulo 15) nearest the
    cycles the steps give, so a counter that wrapped during a long gap is not undercounted.
    """
    estimate = round(steps / period)
    if c0 is None or c1 is None:
        return max(estimate, 1) if estimate > 0 else 0
    residue = (c1 - c0 - estimate) % COUNTER_MODULO
    if residue > COUNTER_MODULO // 2:
        residue -= COUNTER_MODULO
    n = estimate + residue
    if n < 1:  # the same step (a repeat or a reordering), or a counter that wrapped
        return n + COUNTER_MODULO if estimate >= 1 else 0
    return n
