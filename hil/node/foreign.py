"""Foreign traffic on a run's bus: another rig, and intruders.

A node knows what it sent (`OwnFrames`). A frame of one of its own transmit ids that it did not
send is foreign (`Intruders.judge`):

- without SecOC, a ``HIL_Tick`` at the plant, a tick of another run id at a follower
  (`hil.node.runtime`): **another rig** on the bus: `ForeignRigError`, the node stops and the run
  with it. With SecOC a foreign tick (another rig's or a forged one: without the key they look
  alike) cannot reach a follower and is only counted; a rig that hears ticks before its first
  one yields (`hil.transport.isolation`);
- any other: an **intruder**, counted by id and reason (``nodes/<role>.json`` ``intruders``,
  ``metrics.json`` ``intruders``). A frame that no receiver would take (not a classic data
  frame, wrong length, CRC, range) is only counted. One that passes those checks could have
  reached a receiver's inputs undetected (there is no authentication yet), so the node raises
  `IntrusionError`: never a run built on mixed data.

On a bus that gives a node its own frames back (hil.transport.local with ``receive_own_messages``,
SocketCAN with it) `OwnFrames` takes each of them once, as the echo of one of the last
`ECHO_WINDOW_FRAMES` frames it sent; a second copy is foreign. The window counts frames, not
seconds: a node starved of the CPU on a loaded host reads its echoes late, and they are still
its own. A bus that does not echo (`bus_echoes`: hil.transport.local and SocketCAN without
``receive_own_messages``, and udp_multicast's `hil.transport.udp.HostUdpBus`, whose kernel filter
drops the multicast loop's echo by source port) needs no tracking: every frame of an own id it
delivers is foreign.
"""

from __future__ import annotations

from collections import Counter, deque
from collections.abc import Iterable

import can

from hil.errors import RunFailure
from hil.protocol import FrameError, Protocol
from hil.protocol.join import JOIN_MESSAGES
from hil.protocol.timebase import TICK

ECHO_WINDOW_FRAMES = 4096
"""How many of its last sent frames a node expects back as the bus's echo (a bus without the
echo, e.g. SocketCAN, lets the oldest drop out of the window)."""


def bus_echoes(bus: object) -> bool:
    """Whether `bus` gives a node its own frames back: its ``echoes_own_frames`` (set by
    `hil.transport.local.LocalBus`, `hil.transport.udp.HostUdpBus` and `hil.transport.spec.open_bus`), else python-can's
    ``receive_own_messages`` if the bus keeps it; unknown: True (echoes are tracked, the safe
    side: a bus that does not echo lets them drop out of the window)."""
    for name in ("echoes_own_frames", "receive_own_messages"):
        value = getattr(bus, name, None)
        if isinstance(value, bool):
            return value
    return True


class ForeignRigError(RunFailure, RuntimeError):
    """Another rig's traffic on this run's bus: the run stops, naming what was heard."""


class IntrusionError(ForeignRigError):
    """A foreign frame of a node's own id that could have reached another node's inputs."""


def _key(msg: can.Message) -> tuple[int, bool, bool, bool, bytes]:
    return (
        msg.arbitration_id,
        msg.is_extended_id,
        msg.is_remote_frame,
        msg.is_fd,
        bytes(msg.data),
    )


class OwnFrames:
    """The frames one node sent recently, each to be taken once as its echo."""

    def __init__(self, window: int = ECHO_WINDOW_FRAMES) -> None:
        self._pending: Counter[tuple[int, bool, bool, bool, bytes]] = Counter()
        """Copies sent and not echoed yet (echoes come back in sending order)."""
        self._in_window: Counter[tuple[int, bool, bool, bool, bytes]] = Counter()
        self._order: deque[tuple[int, bool, bool, bool, bytes]] = deque()
        self._window = window

    def sent(self, msg: can.Message) -> None:
        key = _key(msg)
        pending, in_window = self._pending, self._in_window
        pending[key] = pending.get(key, 0) + 1  # `+= 1`, without Counter.__missing__
        in_window[key] = in_window.get(key, 0) + 1
        self._order.append(key)
        if len(self._order) > self._window:  # the oldest copy leaves: echoed long ago, or never
            old = self._order.popleft()
            self._in_window[old] -= 1
            # the copies still pending are the newest ones: at most as many as are in the window
            self._pending[old] = min(self._pending[old], self._in_window[old])
            for counter in (self._pending, self._in_window):
                if not counter[old]:
                    del counter[old]

    def is_echo(self, msg: can.Message) -> bool:
        """True (and forgotten) if `msg` is a frame this node sent and has not had back yet."""
        key = _key(msg)
        pending = self._pending
        n = pending.get(key, 0)
        if n <= 0:
            return False
        if n == 1:
            del pending[key]
        else:
            pending[key] = n - 1
        return True


class Intruders:
    """The foreign frames of one node's own ids, by id and reason."""

    def __init__(
        self, protocol: Protocol, role: str, own: Iterable[str], *, authenticated: bool = False
    ) -> None:
        """`authenticated`: the rig checks SecOC MACs, so a foreign frame of an authenticated
        message (or a crypto PDU) cannot reach an input without the sender's key."""
        self.protocol = protocol
        self.authenticated = authenticated
        self._secured = (
            (set(protocol.secured) | set(protocol.crypto_names)) if authenticated else set()
        ) | set(JOIN_MESSAGES)  # the join's own MACs: no node takes one as input
        self.role = role
        self.own_ids = {protocol.spec(name).frame_id: name for name in own}
        self.counts: dict[int, Counter[str]] = {}

    def judge(self, msg: can.Message) -> str:
        """Count a foreign frame of an own id and return its reason; raise if it is another rig
        or could have reached an input undetected."""
        name = self.own_ids[msg.arbitration_id]
        spec = self.protocol.spec(name)
        where = f"{self.role}: a {name} (0x{msg.arbitration_id:03X}) this node did not send"
        if name == TICK and not self.authenticated:
            self._count(msg, "a second tick stream")
            raise ForeignRigError(f"{where}: a second tick stream, another rig on this bus")
        if msg.is_remote_frame or msg.is_error_frame or msg.is_fd:
            reason = "not a classic data frame"
        else:
            try:
                self.protocol.decode(msg.arbitration_id, bytes(msg.data))
            except FrameError as exc:
                reason = f"rejected: {exc.reason.value}"
            else:
                reason = "valid frame"
        if reason == "valid frame" and name in self._secured:
            reason = "valid E2E, authenticated: taken only with its sender's MAC"
        self._count(msg, reason)
        if reason == "valid frame" and spec.receivers:
            raise IntrusionError(
                f"{where}, valid (length, CRC, ranges): {', '.join(spec.receivers)} could have "
                "taken it as input (no authentication): the run's data may be mixed"
            )
        return reason

    def _count(self, msg: can.Message, reason: str) -> None:
        self.counts.setdefault(msg.arbitration_id, Counter())[reason] += 1

    def summary(self) -> dict[str, dict[str, int]]:
        """``{"0x0C0 ECU_EngineStatus": {reason: n}}`` for ``nodes/<role>.json``."""
        return {
            f"0x{fid:03X} {self.own_ids[fid]}": dict(sorted(c.items()))
            for fid, c in sorted(self.counts.items())
        }
