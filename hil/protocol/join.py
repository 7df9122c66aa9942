"""The SecOC join: how a follower started without the run's epoch learns it, replay-proof.

`hil run` and `hil sim` hand every node the run's epoch. A follower started alone with a key
file (a bench ECU or TCU, `hil node`) has none, and an earlier run's ticks carry an epoch of
their own with valid MACs (the same key file): taking the first authentic tick's epoch let a
replayed log drive it. So a follower without the epoch takes it only from the plant's answer to
a challenge of its own:

1. **Challenge** (``ECU_Challenge`` 0x0C2 / ``TCU_Challenge`` 0x102, 8 bytes, no E2E): ``Nonce``
   (bits 0..39, a fresh random 40-bit number per node start) and ``Mac`` (bits 40..63): the first
   3 bytes of AES-128-CMAC under the follower's key over ``frame id (2 bytes, big-endian) ||
   nonce (5 bytes, big-endian)``, as a little-endian 24-bit signal. Sent every
   `CHALLENGE_PERIOD_S` until an answer is taken.
2. **Answer** (``HIL_EpochAnswer`` 0x082, 8 bytes, no E2E), sent by the plant for every
   challenge whose MAC holds under that follower's key: ``Node`` (bits 0..7: 1 ECU, 2 TCU),
   ``Epoch`` (bits 8..39, the run's 32-bit epoch) and ``Mac`` (bits 40..63) under the plant's
   key over ``frame id (2) || node (1) || epoch (4, big-endian) || nonce (5)``: the nonce it
   answers is not on the wire, so only an answer to this follower's current nonce verifies.
3. The follower takes the epoch of the first answer that verifies for its own node and nonce;
   until then it accepts no tick (and no frame of a secured message: there is no freshness value
   without the epoch), and afterwards only ticks of that epoch. An old run's answers were made
   for another nonce (2^-24 to pass per forged or replayed answer), so a replayed log gives it
   nothing; the real plant answers the next challenge.

With ``--no-auth`` there is no join (nothing to derive a MAC from): a bench without keys stays
replayable.
"""

from __future__ import annotations

import secrets
from dataclasses import dataclass

import can

from hil.protocol.protocol import Protocol
from hil.protocol.roles import Role
from hil.protocol.secoc import KeyRing
from hil.protocol.secoc_layout import MAC_BITS
from hil.protocol.values import JoinNode

CHALLENGE_PERIOD_S = 0.1
"""A follower without the epoch repeats its challenge this often."""
NONCE_BITS = 40
ANSWER = "HIL_EpochAnswer"
CHALLENGES = {Role.ECU: "ECU_Challenge", Role.TCU: "TCU_Challenge"}
"""Each follower's challenge message."""
JOIN_MESSAGES = frozenset({ANSWER, *CHALLENGES.values()})
"""Not inputs of a node's inbox: the join handles them (`hil.node.join`)."""
_MAC_SHIFT = 40
_EPOCH_SHIFT = 8
_MAC_MASK = (1 << MAC_BITS) - 1


def new_nonce() -> int:
    return secrets.randbits(NONCE_BITS)


def _nonce_bytes(nonce: int) -> bytes:
    return nonce.to_bytes(NONCE_BITS // 8, "big")


@dataclass(frozen=True)
class JoinIds:
    """The frame ids of the join, from the DBC."""

    challenge: dict[int, Role]  # frame id -> the follower that sends it
    answer: int

    @classmethod
    def of(cls, protocol: Protocol) -> JoinIds:
        return cls(
            {protocol.spec(name).frame_id: role for role, name in CHALLENGES.items()},
            protocol.spec(ANSWER).frame_id,
        )

    def of_role(self, role: Role) -> int:
        return next(fid for fid, r in self.challenge.items() if r is role)

    @property
    def all(self) -> frozenset[int]:
        return frozenset({*self.challenge, self.answer})


def _frame(frame_id: int, value: int) -> can.Message:
    return can.Message(
        arbitration_id=frame_id, data=value.to_bytes(8, "little"), is_extended_id=False
    )


def _classic(msg: can.Message) -> int | None:
    """The 64 payload bits of a classic 8-byte data frame, else None."""
    if msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame or msg.is_fd:
        return None
    return int.from_bytes(msg.data, "little") if len(msg.data) == 8 else None


def challenge(keys: KeyRing, ids: JoinIds, role: Role, nonce: int) -> can.Message:
    """Follower `role`'s challenge frame for `nonce`."""
    fid = ids.of_role(role)
    tag = keys.mac(role.node, fid.to_bytes(2, "big") + _nonce_bytes(nonce))
    return _frame(fid, nonce | tag << _MAC_SHIFT)


def challenged(keys: KeyRing, ids: JoinIds, msg: can.Message) -> tuple[Role, int] | None:
    """(follower, nonce) of an authentic challenge frame, else None (a forged one)."""
    value, role = _classic(msg), ids.challenge.get(msg.arbitration_id)
    if value is None or role is None or role.node not in keys.nodes:
        return None
    nonce = value & ((1 << NONCE_BITS) - 1)
    expected = keys.mac(role.node, msg.arbitration_id.to_bytes(2, "big") + _nonce_bytes(nonce))
    return (role, nonce) if expected == value >> _MAC_SHIFT else None


def _answer_mac(keys: KeyRing, ids: JoinIds, node: int, epoch: int, nonce: int) -> int:
    data = ids.answer.to_bytes(2, "big") + bytes([node]) + epoch.to_bytes(4, "big")
    return keys.mac(Role.PLANT.node, data + _nonce_bytes(nonce))


def answer(keys: KeyRing, ids: JoinIds, role: Role, nonce: int, epoch: int) -> can.Message:
    """The plant's answer to `role`'s challenge `nonce`: the run's `epoch`."""
    node = int(JoinNode[role.name])
    tag = _answer_mac(keys, ids, node, epoch, nonce)
    return _frame(ids.answer, node | epoch << _EPOCH_SHIFT | tag << _MAC_SHIFT)


def answered_epoch(
    keys: KeyRing, ids: JoinIds, msg: can.Message, role: Role, nonce: int
) -> int | None:
    """The epoch of an answer to `role`'s challenge `nonce` whose MAC holds, else None."""
    value = _classic(msg)
    if value is None or msg.arbitration_id != ids.answer:
        return None
    node, epoch = value & 0xFF, (value >> _EPOCH_SHIFT) & 0xFFFFFFFF
    if node != int(JoinNode[role.name]):
        return None
    ok = _answer_mac(keys, ids, node, epoch, nonce) == (value >> _MAC_SHIFT) & _MAC_MASK
    return epoch if ok else None
