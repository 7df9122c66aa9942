"""A receive path that survives its bus: `GuardedBus` wraps any python-can bus.

Whatever arrives or fails on the bus, `GuardedBus.recv` returns a frame or None and the node
goes on; what was not a frame is counted by kind (`RxError`) in `errors` (a node's
``nodes/<role>.json`` ``rx_errors``) and said on the console at most once per
`REPORT_INTERVAL_S` per kind:

- a datagram that is not msgpack (``undecodable datagram``) or unpacks to no valid
  `can.Message` (``invalid message datagram``, e.g. an extended id >= 2^29): skipped;
- an error frame (``error frame``): a bus condition, not data; skipped by a node, passed on to
  a recorder (``pass_error_frames``), which logs it;
- `recv` raising `can.CanError` or `OSError` (``receive error``): a bus that keeps failing
  (`REOPEN_AFTER` errors in a row) is shut down and opened again with exponential back-off
  (``bus reopened``); a bus that has failed without a single good receive for
  `broken_timeout_s` raises `BusBrokenError`, naming the bus and the last error.

Frames that are frames (remote, FD, extended, wrong length, bad CRC, ...) are returned: the
node's `hil.protocol.Receiver` rejects them by reason (``rx_rejected``).
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable
from enum import StrEnum
from typing import Any

import can

from hil.errors import RunFailure

REOPEN_AFTER = 3
"""Receive errors in a row after which the bus is reopened."""
BACKOFF_S = (0.05, 2.0)
"""First and largest wait before a reopen (doubling in between)."""
BROKEN_TIMEOUT_S = 10.0
"""How long a bus may fail without one good receive before the node gives up."""
REPORT_INTERVAL_S = 1.0
"""At most one console line per kind of error in this time."""


class RxError(StrEnum):
    UNDECODABLE = "undecodable datagram"
    INVALID_MESSAGE = "invalid message datagram"
    ERROR_FRAME = "error frame"
    RECEIVE_ERROR = "receive error"
    REOPENED = "bus reopened"


class BusBrokenError(RunFailure, can.CanOperationError):
    """A bus that kept failing for longer than its timeout, reopened or not."""


def classify(exc: BaseException) -> RxError:
    """The kind of a receive exception: a bad datagram (the bus is fine) or a receive error."""
    kind = getattr(exc, "kind", None)  # hil.transport.udp.DatagramError says what it was
    if kind is not None:
        return RxError(kind)
    if isinstance(exc, can.CanOperationError) and "unpack" in str(exc):
        return RxError.UNDECODABLE  # python-can's own udp_multicast bus
    return RxError.RECEIVE_ERROR


class GuardedBus(can.BusABC):
    """`bus` with a receive that never raises on bad traffic (see the module docstring): a
    python-can bus itself, so that whoever holds it sends, filters and shuts down through it.

    `reopen` opens the same bus again (None: the bus is never reopened, only waited for); its
    filters (`set_filters`) go to the wrapped bus, also to a reopened one; `say` gets the
    console lines. Every other attribute is the wrapped bus's.
    """

    def __init__(
        self,
        bus: can.BusABC,
        *,
        name: str,
        reopen: Callable[[], can.BusABC] | None = None,
        say: Callable[[str], None] | None = None,
        pass_error_frames: bool = False,
        broken_timeout_s: float = BROKEN_TIMEOUT_S,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        if not broken_timeout_s > 0:
            raise ValueError(f"broken_timeout_s must be > 0, got {broken_timeout_s}")
        self.bus = bus
        self._bind_send()
        self.name = name
        self.channel_info = f"guarded {getattr(bus, 'channel_info', name)}"
        self.reopen = reopen
        self.say = say
        self.pass_error_frames = pass_error_frames
        self.broken_timeout_s = broken_timeout_s
        self.errors: Counter[RxError] = Counter()
        self._clock = clock
        self._sleep = sleep
        self._said: dict[RxError, tuple[float, int]] = {}
        self._failing_since: float | None = None
        self._failures = 0
        self._reopens = 0
        super().__init__(channel=name, can_filters=getattr(bus, "filters", None))

    def summary(self) -> dict[str, int]:
        """The counts by kind, for ``nodes/<role>.json``."""
        return {kind.value: n for kind, n in sorted(self.errors.items())}

    def recv(self, timeout: float | None = None) -> can.Message | None:
        # a wait of 0 (the frames already queued) needs no deadline: no clock reading per frame
        deadline = None if timeout is None or timeout <= 0.0 else self._clock() + timeout
        while True:
            try:
                msg = self.bus.recv(timeout)
            except (can.CanError, OSError) as exc:
                kind = classify(exc)
                self._count(kind, exc)
                if kind is RxError.RECEIVE_ERROR:
                    self._failed(exc)
                    return None  # the caller looks at its clock and asks again
                msg = None
                bad_datagram = True
            else:
                if self._failures:
                    self._failing_since, self._failures = None, 0
                if msg is not None and not msg.is_error_frame:  # the common case: a frame
                    return msg
                bad_datagram = False
            if msg is not None:
                if not msg.is_error_frame or self.pass_error_frames:
                    if msg.is_error_frame:
                        self._count(RxError.ERROR_FRAME, "logged")
                    return msg
                self._count(RxError.ERROR_FRAME, f"id 0x{msg.arbitration_id:X}")
            elif not bad_datagram:
                return None  # timed out
            if deadline is not None:  # a skipped datagram or error frame: the rest of the wait
                timeout = max(0.0, deadline - self._clock())

    def _failed(self, exc: BaseException) -> None:
        now = self._clock()
        if self._failing_since is None:
            self._failing_since = now
        self._failures += 1
        if now - self._failing_since > self.broken_timeout_s:
            raise BusBrokenError(
                f"bus {self.name} failed for {now - self._failing_since:.1f} s without one good "
                f"receive ({self._failures} errors, {self._reopens} reopens); last error: {exc}"
            ) from exc
        if self._failures < REOPEN_AFTER:
            return
        first, largest = BACKOFF_S
        self._sleep(min(largest, first * 2 ** (self._failures - REOPEN_AFTER)))
        if self.reopen is None:
            return
        try:
            self.bus.shutdown()
        except (can.CanError, OSError):
            pass  # it is broken already
        try:
            self.bus = self.reopen()
            self._bind_send()
            self._apply_filters(self.filters)
        except (can.CanError, OSError, ValueError) as err:
            self._count(RxError.RECEIVE_ERROR, f"reopen failed: {err}")
            return
        self._reopens += 1
        self._count(RxError.REOPENED, f"after {self._failures} receive errors")

    def _count(self, kind: RxError, detail: object) -> None:
        self.errors[kind] += 1
        if self.say is None:
            return
        now = self._clock()
        last, n_then = self._said.get(kind, (None, 0))
        if last is not None and now - last < REPORT_INTERVAL_S:
            return
        n = self.errors[kind]
        more = f" ({n - n_then} since the last report, {n} in all)" if last is not None else ""
        self.say(f"bus {self.name}: {kind.value}{more}: {detail}; going on")
        self._said[kind] = (now, n)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self.recv(timeout), True  # (`recv` is the guard's own: never reached)

    # -- the rest is the wrapped bus --------------------------------------------------------------
    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """The wrapped bus's `send`: bound to it directly (`_bind_send`) unless a subclass
        sends its own way (`hil.faults.delivery.FaultPort`)."""
        self.bus.send(msg, timeout)

    def _bind_send(self) -> None:
        """The hot path: a frame goes to the wrapped bus without a hop through the guard."""
        if type(self).send is GuardedBus.send:
            self.send = getattr(self.bus, "send", self.send)  # type: ignore[method-assign]

    def _apply_filters(self, filters: can.typechecking.CanFilters | None) -> None:
        set_filters = getattr(self.bus, "set_filters", None)  # (a test's scripted bus has none)
        if set_filters is not None:
            set_filters(filters)

    def fileno(self) -> int:
        return self.bus.fileno()

    @property
    def state(self) -> can.BusState:
        return self.bus.state

    @state.setter
    def state(self, new_state: can.BusState) -> None:
        self.bus.state = new_state

    @property
    def protocol(self) -> can.CanProtocol:
        return self.bus.protocol

    def shutdown(self) -> None:
        self.bus.shutdown()
        super().shutdown()

    def __del__(self) -> None:
        """Nothing: the wrapped bus answers for itself (python-can's would shut it down)."""

    def __getattr__(self, name: str) -> Any:
        if name == "bus":  # not there yet (a copy, or before `__init__`): no recursion
            raise AttributeError(name)
        return getattr(self.bus, name)
