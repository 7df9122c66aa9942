"""A node's side of the SecOC join (`hil.protocol.join`) and the plant's start on a shared bus.

- `FollowerJoin`: an ECU or TCU with keys but without the run's epoch (a bench node started
  alone with a key file) challenges every `CHALLENGE_PERIOD_S`, each time with a fresh nonce,
  until an answer of the plant verifies for it (at most `ANSWERS_PER_CHALLENGE` judged per
  challenge); the epoch is then its session's (`Session.joins`: never a tick's).
- `PlantJoin`: the plant answers every authentic challenge (each node and nonce at most once
  per half a period: replayed challenges cannot make it flood the bus).
- `before_first_tick`: the master's start. It listens `LISTEN_STEPS` tick periods and a random
  back-off of up to `BACKOFF_S`; a tick heard then (any tick stream: another rig's, or forged)
  makes it yield (`RigYieldError`, exit 1 naming what it heard) before it sends one of its own,
  so of two rigs started together on one bus the later yields and the earlier runs on. A bench
  plant (no epoch from a parent) then waits up to its follower timeout (`JOIN_WAIT_S` without
  one) until every follower it waits
  for has joined. After the first tick a foreign tick is only counted (`hil.node.foreign`).
"""

from __future__ import annotations

import random
import time
from collections.abc import Iterable
from typing import TYPE_CHECKING, cast

import can

from hil.node.foreign import ForeignRigError
from hil.protocol.errors import FrameError
from hil.protocol.join import (
    CHALLENGE_PERIOD_S,
    JoinIds,
    answer,
    answered_epoch,
    challenge,
    challenged,
    new_nonce,
)
from hil.protocol.messages import HilTick
from hil.protocol.protocol import Protocol
from hil.protocol.roles import Role
from hil.protocol.secoc import Session
from hil.protocol.timebase import STEP_S
from hil.protocol.values import JoinNode

if TYPE_CHECKING:
    from hil.node.runtime import Node

LISTEN_STEPS = 3
"""The master listens at least this many tick periods before its first tick."""
BACKOFF_S = 0.5
"""And a random back-off of up to this long on top (two rigs started together)."""
JOIN_WAIT_S = 5.0
"""A bench plant without a follower timeout waits this long at most for its followers to join
before its first tick (with one: that long, `hil node --follower-timeout`)."""
ANSWERS_KEPT = 16
ANSWERS_PER_CHALLENGE = 2
"""A follower judges at most this many answers naming it per challenge, then waits for its
next challenge's fresh nonce: a forger guesses the 24-bit MAC at 20 tries a second at most
(about 10 days for an even chance), not at the bus's rate."""


class RigYieldError(ForeignRigError):
    """Another rig's tick stream heard before this rig's first tick: this one yields."""


class FollowerJoin:
    """An ECU or TCU without the run's epoch: its challenge, and the answer that gives it."""

    def __init__(self, protocol: Protocol, role: Role, session: Session) -> None:
        self.ids = JoinIds.of(protocol)
        self.role = role
        self.session = session
        session.joins = True
        session.synced = False
        self.nonce = new_nonce()
        self._next_s = 0.0
        self._budget = 0
        """Answers still judged against the current nonce (`ANSWERS_PER_CHALLENGE`)."""
        self.rejected = 0
        """Answers that did not verify for this node's nonce (forged, replayed, another's)."""

    @property
    def joined(self) -> bool:
        return self.session.epoch is not None

    def due(self, now_s: float) -> can.Message | None:
        """The challenge to send now, if the node has no epoch and a period has passed."""
        if self.joined or now_s < self._next_s:
            return None
        self._next_s = now_s + CHALLENGE_PERIOD_S
        self.nonce, self._budget = new_nonce(), ANSWERS_PER_CHALLENGE  # a fresh nonce each time
        return challenge(self.session.keys, self.ids, self.role, self.nonce)

    def on_frame(self, msg: can.Message) -> None:
        """A frame of the join's ids: an answer for this node's nonce gives the epoch."""
        if msg.arbitration_id != self.ids.answer or self.joined:
            return None
        if self._budget <= 0:  # no guessing of the 24-bit MAC: a few answers per challenge
            self.rejected += 1
            return None
        epoch = answered_epoch(self.session.keys, self.ids, msg, self.role, self.nonce)
        if epoch is None:
            if self._for_me(msg):
                self._budget -= 1
            self.rejected += 1
        else:
            self.session.epoch = epoch
        return None

    def _for_me(self, msg: can.Message) -> bool:
        """An answer that names this node (another follower's answer costs it nothing)."""
        return len(msg.data) == 8 and msg.data[0] == int(JoinNode[self.role.name])

    def summary(self) -> dict[str, object]:
        return {"joined": self.joined, "answers_rejected": self.rejected}


class PlantJoin:
    """The plant's answers to the followers' challenges."""

    def __init__(self, protocol: Protocol, session: Session) -> None:
        self.ids = JoinIds.of(protocol)
        self.session = session
        self.joined: set[Role] = set()
        self.rejected = 0
        """Challenges whose MAC did not hold (forged)."""
        self._answered: dict[tuple[Role, int], float] = {}

    def on_frame(self, msg: can.Message) -> can.Message | None:
        """The answer to send for an authentic challenge (None: none, or answered just now)."""
        if msg.arbitration_id not in self.ids.challenge or self.session.epoch is None:
            return None
        got = challenged(self.session.keys, self.ids, msg)
        if got is None:
            self.rejected += 1
            return None
        now = time.monotonic()
        if now - self._answered.get(got, -1e9) < CHALLENGE_PERIOD_S / 2:
            return None
        if len(self._answered) >= ANSWERS_KEPT:
            self._answered.clear()
        self._answered[got] = now
        self.joined.add(got[0])
        return answer(self.session.keys, self.ids, got[0], got[1], self.session.epoch)

    def summary(self) -> dict[str, object]:
        return {
            "joined": sorted(r.node for r in self.joined),
            "challenges_rejected": self.rejected,
        }


def join_of(
    protocol: Protocol, role: str, session: Session | None, is_master: bool
) -> FollowerJoin | PlantJoin | None:
    """A node's side of the join: the plant answers; a follower without the epoch asks; none
    without SecOC or with the epoch given."""
    if session is None:
        return None
    if is_master:
        return PlantJoin(protocol, session)
    return FollowerJoin(protocol, Role.of(role), session) if session.epoch is None else None


def _followers(replies: Iterable[str], protocol: Protocol) -> set[Role]:
    """The followers whose replies the master waits for."""
    senders = {protocol.spec(n).senders[0] for n in replies}
    return {r for r in (Role.ECU, Role.TCU) if r.node in senders}


def before_first_tick(node: Node, *, wait_for_joins: bool) -> set[Role]:
    """The master's listen before its first tick (see the module); frames heard are handled.
    Returns the followers that were waited for and have not joined."""
    tick_id = node.protocol.spec(HilTick.NAME).frame_id
    listen_until = (
        time.monotonic() + LISTEN_STEPS * STEP_S + random.SystemRandom().uniform(0.0, BACKOFF_S)
    )
    join = cast(PlantJoin | None, node.join)
    expected = _followers(node.adapter.replies, node.protocol) if wait_for_joins else set()
    wait_s = node.follower_timeout_s if node.follower_timeout_s is not None else JOIN_WAIT_S
    join_until = time.monotonic() + wait_s
    while True:
        now = time.monotonic()
        missing = expected - join.joined if join is not None else set()
        if now >= listen_until and (not missing or now >= join_until):
            break
        deadline = listen_until if now < listen_until else join_until
        msg = node.bus.recv(max(0.0, min(deadline - now, 0.05)))
        if msg is None:
            continue
        if msg.arbitration_id == tick_id and not msg.is_extended_id:
            raise RigYieldError(_heard(node, msg))
        node.handle(msg)
    return missing


def _heard(node: Node, msg: can.Message) -> str:
    try:
        tick = cast(HilTick, node.protocol.decode(msg.arbitration_id, bytes(msg.data)).message)
        what = f"a HIL_Tick of run id {tick.run_id} (step {tick.step_index})"
    except FrameError:  # an undecodable tick frame is still a tick stream
        what = "a HIL_Tick frame"
    return (
        f"{node.adapter.role}: heard {what} before its first tick: another rig runs on this "
        "bus, this one yields"
    )
